"""Rendering RGB-D datasets from MuJoCo (fixed and library ALOHA scenes) and ManiSkill scenes on the CPU."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

import geoalign_rl.geometry.render as render_mod
from geoalign_rl.atomic import partial_dir
from geoalign_rl.config import ConfigError
from geoalign_rl.geometry.dataset import PIXEL_CLASSES, UNLABELLED
from geoalign_rl.geometry.render import MANISKILL_VIEWS, RenderConfig, plan_episodes, render_dataset

HAS_ALOHA = importlib.util.find_spec("gym_aloha") is not None
needs_aloha = pytest.mark.skipif(not HAS_ALOHA, reason="needs the aloha extra (pip install -e .[aloha])")
ARRAYS = ("rgb", "depth", "raw_depth", "intrinsics", "episode", "classes", "frame_classes")


def tiny_library(**kw) -> RenderConfig:
    base = dict(source="mujoco", objects="library", episodes=2, held_out_objects=1, frames_per_episode=2, width=32,
                height=32, shard_size=1, seed=3)  # fmt: skip
    return RenderConfig.from_preset("cpu", **{**base, **kw})


def test_presets_and_episode_plan():
    large = RenderConfig.from_preset("large")
    assert large.frame_count() >= 20_000 and (large.width, large.height) == (160, 160)
    plan = plan_episodes(large)
    assert len(plan) == large.episodes + large.held_out_objects == 2800
    assert [e.index for e in plan] == list(range(len(plan)))
    ms = [e for e in plan if e.source == "maniskill"]
    held = [e for e in plan if e.held_out]
    assert len(ms) == 650 and len(held) == 200 and all(e.source == "mujoco" for e in held)
    assert large.frame_count() == large.frames_per_episode * (MANISKILL_VIEWS * len(ms) + len(plan) - len(ms)) == 27_600
    assert RenderConfig.from_preset("cpu").maniskill_episodes() == 30  # mixed: half, as before
    with pytest.raises(ConfigError, match="held_out_objects=3 is invalid: expected 0 unless objects='library'"):
        RenderConfig.from_preset("cpu", held_out_objects=3)


@needs_aloha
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
    classes = np.asarray(ds.classes)
    glass = classes == PIXEL_CLASSES.index("transparent")
    assert glass.any() and (raw[glass] == 0).all()  # holes on glass
    assert ds.meta["episode_info"][0]["scene"] == "fixed"
    # same seed, same frames
    again = render_dataset(cfg, tmp_path / "mj2")
    assert np.array_equal(np.asarray(again.depth), depth)


@needs_aloha
def test_render_library_with_held_out_objects(tmp_path):
    ds = render_dataset(tiny_library(), tmp_path / "lib")
    assert len(ds) == 6 and ds.meta["shards"] == 3 and ds.splits["test_objects"] == [2]
    assert sorted(ds.splits["train"] + ds.splits["val"] + ds.splits["test"]) == [0, 1]
    info = ds.meta["episode_info"]
    for e, episode in enumerate(info):  # the evaluation's props only in the test_objects split
        evaluation = {o["kind"].startswith("eval/") for o in episode["objects"]}
        assert evaluation == {e in ds.splits["test_objects"]} and episode["held_out"] == (e == 2)
    classes = np.asarray(ds.classes)
    assert classes.max() < len(PIXEL_CLASSES) and (classes > 0).any()  # labelled, some object pixels
    bits = np.asarray(ds.frame_classes)
    assert all((bits[i] >> c) & 1 == (classes[i] == c).any() for i in range(len(ds)) for c in range(len(PIXEL_CLASSES)))
    assert render_dataset(tiny_library(), tmp_path / "lib").path == ds.path  # a finished render is not redone


@needs_aloha
def test_a_killed_render_resumes_to_the_same_dataset(tmp_path, monkeypatch):
    reference = render_dataset(tiny_library(), tmp_path / "ref")
    real = render_mod._Renderers.render
    calls = {"n": 0}

    def killed_in_the_second_shard(self, episode, frames):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, episode, frames)

    monkeypatch.setattr(render_mod._Renderers, "render", killed_in_the_second_shard)
    with pytest.raises(KeyboardInterrupt):
        render_dataset(tiny_library(), tmp_path / "run")
    partial = partial_dir(tmp_path / "run")
    assert sorted(p.name for p in partial.glob("shard_*")) == ["shard_00000"] and not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="holds shards of another render"):
        render_dataset(tiny_library(seed=4), tmp_path / "run")
    monkeypatch.setattr(render_mod._Renderers, "render", real)
    resumed = render_dataset(tiny_library(), tmp_path / "run")
    assert calls["n"] == 2  # the first shard was not rendered again
    for name in ARRAYS:
        assert np.array_equal(getattr(resumed, name), getattr(reference, name)), name
    assert resumed.meta == reference.meta and not partial.exists()


@pytest.mark.slow  # 19 s (SAPIEN scene build); the MuJoCo and library renders cover the writer by default
def test_render_maniskill(tmp_path):
    cfg = RenderConfig.from_preset("cpu", source="maniskill", tasks=("PickCube-v1",), episodes=1, frames_per_episode=2, width=48, height=48)
    ds = render_dataset(cfg, tmp_path / "ms")
    assert len(ds) == 4  # 2 frames x (base_camera, hand_camera)
    assert sorted(ds.meta["cameras"]) == ["PickCube-v1/base_camera", "PickCube-v1/hand_camera"]
    depth = np.asarray(ds.depth)
    assert (depth > 0).mean() > 0.5 and depth.max() <= 20
    assert not np.array_equal(depth[0], depth[2])  # the arm moved between frames
    assert (np.asarray(ds.classes) == UNLABELLED).all() and ds.meta["episode_info"] == [{"source": "maniskill", "task": "PickCube-v1"}]
