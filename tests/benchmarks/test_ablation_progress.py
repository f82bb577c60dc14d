"""``benchmarks/ablation_progress.py``: stage thresholds come from each task file, counts from the log."""

import json
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def progress(benchmark_script):
    return benchmark_script("ablation_progress")


def test_stage_thresholds_follow_the_task(progress):
    # transparent_bottle has five stages (contact at 0.2), the plate tasks four (contact at 0.25)
    assert progress.stage_reached("aloha/transparent_bottle", 0.22, 1)
    assert not progress.stage_reached("aloha/plate_top", 0.22, 1)
    assert progress.stage_reached("aloha/plate_top", 0.5, 2)
    assert not progress.stage_reached("aloha/plate_top", 0.49, 2)


def test_table_counts_the_log(progress, tmp_path):
    rows = [("aloha/plate_top", 0.01, False), ("aloha/plate_top", 0.3, False), ("aloha/plate_top", 1.0, True),
            ("aloha/transparent_bottle", 0.45, False)]
    with open(tmp_path / "episodes.v.jsonl", "w") as f:
        for task, peak, ok in rows:
            f.write(json.dumps({"task": task, "max_reward": peak, "success": ok}) + "\n")
    out = subprocess.run([sys.executable, progress.__file__, str(tmp_path)], capture_output=True, text=True, check=True).stdout
    line = [l for l in out.splitlines() if l.startswith("| v ")][0]
    assert [c.strip() for c in line.strip("|").split("|")] == ["v", "4", "1", "44.00", "37.50", "3", "2"]


def test_empty_directory_is_an_error(progress, tmp_path):
    r = subprocess.run([sys.executable, progress.__file__, str(tmp_path)], capture_output=True, text=True)
    assert r.returncode != 0 and "no episodes" in r.stderr
