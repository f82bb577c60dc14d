"""Rendering RGB-D datasets from MuJoCo (ALOHA + glass) and ManiSkill scenes on the CPU."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from geoalign_rl.geometry.render import RenderConfig, render_dataset

HAS_ALOHA = importlib.util.find_spec("gym_aloha") is not None


@pytest.mark.skipif(not HAS_ALOHA, reason="needs the aloha extra (pip install -e .[aloha])")
def test_render_mujoco(tmp_path):
    cfg = RenderConfig.from_preset("cpu", source="mujoco", episodes=3, frames_per_episode=3, width=64, height=48, seed=1)
    ds = render_dataset(cfg, tmp_path / "mj")
    assert len(ds) == 9 and ds.meta["episodes"] == 3 and ds.rgb.shape == (9, 48, 64, 3)
    depth, raw = np.asarray(ds.depth), np.asarray(ds.raw_depth)
    valid = depth > 0
    assert valid.mean() > 0.2 and depth[valid].max() <= 20 and depth[valid].min() > 0.01
    assert (raw[~valid] == 0).all() and (raw > 0).mean() < valid.mean()  # raw depth misses pixels
    assert np.asarray(ds.rgb).std() > 10
    K = np.asarray(ds.intrinsics[0])
    assert K[0, 2] == 32 and K[1, 2] == 24 and K[0, 0] == K[1, 1] > 0
    # same seed, same frames
    again = render_dataset(cfg, tmp_path / "mj2")
    assert np.array_equal(np.asarray(again.depth), depth)


def test_render_maniskill(tmp_path):
    cfg = RenderConfig.from_preset("cpu", source="maniskill", tasks=("PickCube-v1",), episodes=1, frames_per_episode=2, width=48, height=48)
    ds = render_dataset(cfg, tmp_path / "ms")
    assert len(ds) == 4  # 2 frames x (base_camera, hand_camera)
    assert sorted(ds.meta["cameras"]) == ["PickCube-v1/base_camera", "PickCube-v1/hand_camera"]
    depth = np.asarray(ds.depth)
    assert (depth > 0).mean() > 0.5 and depth.max() <= 20
    assert not np.array_equal(depth[0], depth[2])  # the arm moved between frames
