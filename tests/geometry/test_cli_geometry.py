"""``geoalign geometry``: every action has --help; import, eval and cache run end to end on tiny data."""

from __future__ import annotations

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
    rows = json.loads(out.read_text())
    assert rows["post-trained"]["images"] == tiny_dataset.frames("test").size


def test_cache_from_npy(tmp_path):
    images = np.random.default_rng(0).integers(0, 256, (3, 2, 3, 28, 28), dtype=np.uint8)
    np.save(tmp_path / "images.npy", images)
    ckpt = save_state_dict(load_depth_anything_v2(), tmp_path / "w.pth")
    argv = ["geometry", "cache", "--demos", str(tmp_path / "images.npy"), "--out", str(tmp_path / "cache"), "--ckpt", str(ckpt), "--precision", "float32"]
    assert main(argv) == 0
    cache = GEPFeatureCache(tmp_path / "cache")
    assert cache.features.shape == (3, 2, 96, 16, 16)  # cpu preset: 112x112 -> 16x16 grid
    assert cache.meta["checkpoint"] == str(ckpt)
