"""``geoalign eval`` on LIBERO: a random policy, 2 episodes on one task of each of the four suites.

Run in a subprocess: robosuite and dm_control (the ALOHA tests) in one process print an EGL error
at exit, and a subprocess is what a user runs. The default run caps episodes with ``--max-steps``;
the ``slow`` test runs the full protocol (10 settle steps + 220 / 280 / 300 / 520 policy steps).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("libero.libero")

ONE_PER_SUITE = (
    "libero_spatial/pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "libero_object/pick_up_the_alphabet_soup_and_place_it_in_the_basket",
    "libero_goal/open_the_middle_drawer_of_the_cabinet",
    "libero_10/LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
)
BUDGETS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}


def _eval(out: Path, *extra: str, timeout: int) -> list[dict]:
    cmd = [sys.executable, "-m", "geoalign_rl.cli", "eval", "--random", "--episodes", "2", "--out", str(out), *extra]
    for task in ONE_PER_SUITE:
        cmd += ["--task", task]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "LIBERO by suite" in done.stdout and "| Spatial | Object | Goal | Long | Avg. |" in done.stdout
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def _check(records: list[dict], max_steps: int | None) -> None:
    assert [(r["task"], r["seed"]) for r in records] == [(t, s) for t in ONE_PER_SUITE for s in (0, 1)]
    for r in records:
        budget = max_steps or BUDGETS[r["task"].split("/")[0]]
        assert r["variant"] == "random" and 1 <= r["steps"] <= budget
        assert r["success"] or r["steps"] == budget  # an episode ends on success or at its budget


def test_eval_one_task_per_suite_random(tmp_path):
    records = _eval(tmp_path / "eval", "--max-steps", "2", timeout=600)
    _check(records, max_steps=2)
    assert "LIBERO by suite" in (tmp_path / "eval" / "results.md").read_text()


@pytest.mark.slow
def test_eval_full_protocol_random(tmp_path):
    _check(_eval(tmp_path / "eval", timeout=3600), max_steps=None)
