"""``benchmarks/view_coverage.py``: the share of resets whose objects a (zoomed) camera keeps in reach."""

import json

import pytest


@pytest.fixture(scope="module")
def coverage(benchmark_script):
    return benchmark_script("view_coverage")


def test_a_zoom_that_crops_too_far_loses_objects_and_the_plain_view_keeps_them(coverage, tmp_path):
    plain = coverage.main(["--task", "aloha/plate_top", "--cameras", "cam_high", "--image-size", "48",
                           "--resets", "4", "--out", str(tmp_path / "plain.json")])
    assert plain["in_view"] == {"cam_high": {"plate": 1.0, "block": 1.0}}
    assert json.loads((tmp_path / "plain.json").read_text())["in_view"] == plain["in_view"]
    cropped = coverage.main(["--task", "aloha/plate_top", "--cameras", "cam_high", "--image-size", "48",
                             "--camera-zoom", "cam_high=12", "--resets", "4"])
    assert min(cropped["in_view"]["cam_high"].values()) < 1.0  # a twelvefold crop misses an object somewhere
    assert all(cam == "cam_high" for _, cam, _ in cropped["out_of_view"])


def test_a_malformed_zoom_is_one_line(coverage):
    with pytest.raises(SystemExit, match="--camera-zoom 'cam_high:2' is invalid: expected CAMERA=FACTOR"):
        coverage.main(["--task", "aloha/plate_top", "--camera-zoom", "cam_high:2"])
