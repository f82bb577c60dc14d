"""``geoalign geometry``: every action has --help; import, eval and cache run end to end on tiny data."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch
from PIL import Image

from geoalign_rl.cli import main
from geoalign_rl.geometry.cache import GEPFeatureCache
from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2, save_state_dict


@pytest.mark.parametrize("action", ["render", "import", "train", "eval", "cache"])
def test_help(action, capsys):
    with pytest.raises(SystemExit) as e:
        main(["geometry", action, "--help"])
    assert e.value.code == 0 and "usage" in capsys.readouterr().out


def test_group_without_action_prints_help(capsys):
    assert main(["geometry"]) == 2
    assert "render" in capsys.readouterr().out


def test_import_then_eval(tmp_path, tiny_dataset, capsys):
    root = tmp_path / "folder"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(3):
        Image.fromarray(np.full((28, 28, 3), 80 * i, np.uint8)).save(root / "rgb" / f"{i}.png")
        Image.fromarray(np.full((28, 28), 500 + 100 * i, np.uint16)).save(root / "depth" / f"{i}.png")
    assert main(["geometry", "import", str(root), "--out", str(tmp_path / "imported")]) == 0
    assert "3 frames, 3 episodes" in capsys.readouterr().out

    torch.manual_seed(0)
    before = save_state_dict(load_depth_anything_v2(), tmp_path / "before.pth")
    after = save_state_dict(load_depth_anything_v2(), tmp_path / "after.pth")
    out = tmp_path / "table.json"
    argv = ["geometry", "eval", "--data", str(tiny_dataset.path), "--ckpt", str(after), "--before", str(before), "--image-size", "28", "--json", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "| before post-training |" in text and "| post-trained |" in text and "AbsRel" in text
    # a store without test_objects and classes (as rendered before them): those parts are skipped, saying why
    assert "Skipped: test_objects:" in text and "Skipped: per-class tables:" in text
    report = json.loads(out.read_text())
    assert list(report["splits"]) == ["test"] and report["splits"]["test"]["classes"] == {}
    rows = report["splits"]["test"]["rows"]
    assert list(rows) == ["before post-training", "post-trained", "constant (train median)"]
    assert rows["post-trained"]["images"] == tiny_dataset.frames("test").size
    assert main(argv[:-2] + ["--split", "test_objects"]) == 1  # nothing to evaluate


HAS_ALOHA = importlib.util.find_spec("gym_aloha") is not None


@pytest.mark.skipif(not HAS_ALOHA, reason="needs the aloha extra (pip install -e .[aloha])")
def test_render_library_then_eval_per_split_and_class(tmp_path, capsys):
    data = tmp_path / "rgbd"
    argv = ["geometry", "render", "--out", str(data), "--source", "mujoco", "--objects", "library", "--episodes", "3",
            "--held-out-objects", "1", "--frames-per-episode", "2", "--size", "32", "32", "--shard-size", "2"]
    assert main(argv) == 0
    assert '"test_objects": 1' in capsys.readouterr().out
    weights = save_state_dict(load_depth_anything_v2(), tmp_path / "w.pth")
    md, js = tmp_path / "t.md", tmp_path / "t.json"
    assert main(["geometry", "eval", "--data", str(data), "--ckpt", str(weights), "--image-size", "28",
                 "--markdown", str(md), "--json", str(js)]) == 0
    report = json.loads(js.read_text())
    assert list(report["splits"]) == ["test", "test_objects"] and not report["skipped"]
    for split in report["splits"].values():
        assert split["classes"] and set(split["classes"]) <= {"scene", "opaque", "transparent", "thin", "reflective"}
        for rows in (split["rows"], *split["classes"].values()):
            assert list(rows) == ["post-trained", "constant (train median)"]
    text = md.read_text()
    assert "## test_objects split of" in text and "### test: scene pixels" in text


def test_cache_from_npy(tmp_path):
    images = np.random.default_rng(0).integers(0, 256, (3, 2, 3, 28, 28), dtype=np.uint8)
    np.save(tmp_path / "images.npy", images)
    ckpt = save_state_dict(load_depth_anything_v2(), tmp_path / "w.pth")
    argv = ["geometry", "cache", "--demos", str(tmp_path / "images.npy"), "--out", str(tmp_path / "cache"), "--ckpt", str(ckpt), "--precision", "float32"]
    assert main(argv) == 0
    cache = GEPFeatureCache(tmp_path / "cache")
    assert cache.features.shape == (3, 2, 96, 16, 16)  # cpu preset: 112x112 -> 16x16 grid
    assert cache.meta["checkpoint"] == str(ckpt)
