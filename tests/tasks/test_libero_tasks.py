"""The LIBERO task family in the registry: ids, instructions, budgets, benchmark suites, lazy import."""

from __future__ import annotations

import subprocess
import sys

import pytest

from geoalign_rl.tasks.libero import LIBERO_TASK_NAMES, SUITE_MAX_STEPS, instruction_of
from geoalign_rl.tasks.registry import BENCHMARK_SUITES, get_task, list_tasks, suite_tasks


def test_suites_ids_and_budgets():
    assert {s: len(n) for s, n in LIBERO_TASK_NAMES.items()} == {
        "libero_spatial": 10, "libero_object": 10, "libero_goal": 10, "libero_10": 10, "libero_90": 90}  # fmt: skip
    assert SUITE_MAX_STEPS == {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520, "libero_90": 400}
    for suite, names in LIBERO_TASK_NAMES.items():
        specs = list_tasks(suite)
        assert sorted(s.name for s in specs) == sorted(names)
        assert {s.max_episode_steps for s in specs} == {SUITE_MAX_STEPS[suite]}
        assert {s.cameras for s in specs} == {("agentview", "robot0_eye_in_hand")}
    spec = get_task("libero_10/KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it")
    assert spec.suite == "libero_10" and spec.instruction == "turn on the stove and put the moka pot on it"
    assert get_task("maniskill/PickCube-v1").suite == "maniskill"  # the other families are untouched


def test_benchmark_suites_follow_libero_order():
    for suite in ("libero_spatial", "libero_object", "libero_goal", "libero_10"):
        assert suite_tasks(suite) == [f"{suite}/{n}" for n in LIBERO_TASK_NAMES[suite]]
    assert suite_tasks("libero_all") == [t for s in ("libero_spatial", "libero_object", "libero_goal", "libero_10")
                                         for t in suite_tasks(s)]
    assert len(BENCHMARK_SUITES["libero_all"]) == 40
    assert len(suite_tasks("libero_90")) == 90  # a registry suite, not part of the protocol
    with pytest.raises(KeyError, match="libero_all"):
        suite_tasks("libero_al")


def test_listing_tasks_does_not_import_libero():
    code = ("import sys; from geoalign_rl.tasks.registry import list_tasks, suite_tasks; "
            "n = len(list_tasks()); suite_tasks('libero_all'); "
            "bad = [m for m in ('libero', 'robosuite') if m in sys.modules]; print(n, bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    count, modules = out.split(" ", 1)
    assert int(count) >= 130 and modules.strip() == "[]"


def test_missing_libero_names_the_extra(monkeypatch):
    import importlib.util

    from geoalign_rl.tasks import make_env

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name.startswith("libero") else real(name, *a))
    with pytest.raises(ImportError, match=r"geoalign-rl\[libero\]"):
        make_env("libero_goal/open_the_middle_drawer_of_the_cabinet")


def test_names_and_instructions_match_installed_libero():
    pytest.importorskip("libero.libero")
    from geoalign_rl.envs.libero import load_benchmark

    for suite, names in LIBERO_TASK_NAMES.items():
        _, bench = load_benchmark(suite)
        assert tuple(bench.get_task_names()) == names, suite
        assert [instruction_of(t.name) for t in bench.tasks] == [t.language for t in bench.tasks], suite


def test_the_suite_table_marks_cells_on_demonstration_seeds():
    from geoalign_rl.tasks.libero import libero_table

    records = [{"variant": "v", "task": "libero_spatial/t", "seed": i, "success": True, "demo_seed": i < 2}
               for i in range(4)]
    row = libero_table(records).splitlines()[-1]
    assert row.count("(2 on demo seeds: not held out)") == 2  # Spatial and Avg.
