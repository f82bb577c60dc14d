"""benchmarks/ladder_rung3.sh as a dry run (GEOALIGN=echo): what each option puts on the command lines."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _dry_run(tmp_path, **env) -> list[str]:
    run = subprocess.run(["bash", "benchmarks/ladder_rung3.sh", str(tmp_path / "r"), "plate_top"], cwd=ROOT,
                         env={**os.environ, "GEOALIGN": "echo geoalign", "SKIP_TEST": "1", **env},
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    return run.stdout.splitlines()


def test_zoom_goes_to_the_collection_and_reader_args_to_every_training(tmp_path):
    lines = _dry_run(tmp_path, CAMERA_ZOOM="cam_high=2", READER_ARGS="--pose-mask-symmetric-yaw --pose-keypoint-weight 10")
    collect = [line for line in lines if " demos collect " in line]
    trains = [line for line in lines if " train " in line]
    assert len(collect) == 1 and "--camera-zoom cam_high=2 --out" in collect[0]
    assert len(trains) == 3 and all("--pose-mask-symmetric-yaw --pose-keypoint-weight 10" in t for t in trains)
    assert not any(" eval " in line for line in lines)  # SKIP_TEST


def test_without_options_the_commands_are_the_defaults(tmp_path):
    lines = _dry_run(tmp_path)
    assert not any("--camera-zoom" in line or "--pose-keypoint-weight" in line for line in lines)
    assert sum(" train " in line for line in lines) == 3
