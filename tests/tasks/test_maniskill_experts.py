"""ManiSkill's motion planners in their numpy-1 subprocess, and control-mode conversion."""

from __future__ import annotations

import json

import pytest

from geoalign_rl.tasks.maniskill.experts import (
    PLANNER_TASKS,
    MotionPlanningExpert,
    convert_control_mode,
    numpy1_overlay,
)
from geoalign_rl.tasks.maniskill.standard import STANDARD_SUITE


def test_every_suite_task_has_a_planner():
    assert set(STANDARD_SUITE) == set(PLANNER_TASKS)


@pytest.mark.slow
def test_planner_records_successful_plans(tmp_path):
    # the default run exercises the planner and the conversion through tests/demos/test_maniskill_demos.py
    run = MotionPlanningExpert("PickCube-v1", timeout_s=300).run([3], tmp_path, "plans")
    assert [a.seed for a in run.attempts] == [3]
    assert all(a.success and a.length > 10 for a in run.attempts)  # 10/10 in NOTES.md
    index = json.loads(run.traj_path.with_suffix(".json").read_text())
    assert [e["episode_seed"] for e in index["episodes"]] == [3]
    assert {e["control_mode"] for e in index["episodes"]} == {"pd_joint_pos"}


@pytest.mark.slow
def test_conversion_keeps_seeds(tmp_path):
    run = MotionPlanningExpert("PickCube-v1", timeout_s=300).run([3, 4], tmp_path, "plans")
    converted = convert_control_mode(run.traj_path, "pd_ee_delta_pose", timeout_s=300)
    index = json.loads(converted.with_suffix(".json").read_text())
    assert [e["episode_seed"] for e in index["episodes"]] == [3, 4]
    assert {e["control_mode"] for e in index["episodes"]} == {"pd_ee_delta_pose"}


def test_missing_overlay_and_unknown_task_are_clear_errors(tmp_path, monkeypatch):
    assert (numpy1_overlay() / "numpy").is_dir()
    monkeypatch.setenv("GEOALIGN_NUMPY1_OVERLAY", str(tmp_path))
    with pytest.raises(RuntimeError, match="numpy 1.x overlay .* is missing"):
        MotionPlanningExpert("PickCube-v1").run([0], tmp_path)
    with pytest.raises(ValueError, match="no ManiSkill motion planner for env_id='PushT-v1'"):
        MotionPlanningExpert("PushT-v1")
