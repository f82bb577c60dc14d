"""Randomized ALOHA scenes: seeded, compiled with the right class per geom, rendered with class masks."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from geoalign_rl.config import ConfigError
from geoalign_rl.geometry.dataset import PIXEL_CLASSES
from geoalign_rl.geometry.mujoco_scene import FREE_CAMERA, SceneConfig, build_scene_model, sample_arm_pose, sample_scene, sample_view

HAS_ALOHA = importlib.util.find_spec("gym_aloha") is not None
needs_aloha = pytest.mark.skipif(not HAS_ALOHA, reason="needs the aloha extra (pip install -e .[aloha])")


def test_scenes_are_seeded_and_randomized():
    cfg = SceneConfig()
    a = sample_scene(np.random.default_rng([0, 1]), cfg, held_out=False)
    assert a == sample_scene(np.random.default_rng([0, 1]), cfg, held_out=False)
    b = sample_scene(np.random.default_rng([0, 2]), cfg, held_out=False)
    assert a.objects != b.objects and a.lights != b.lights and a.table_rgba != b.table_rgba
    assert a.layout == "library" and all(not o.kind.startswith("eval/") for o in a.objects)
    held = sample_scene(np.random.default_rng(0), cfg, held_out=True)
    assert held.layout != "library" and all(o.kind.startswith("eval/") for o in held.objects)
    with pytest.raises(ConfigError, match=r"lookat_prob=2"):
        SceneConfig(lookat_prob=2)


@needs_aloha
def test_model_classes_follow_the_objects():
    cfg = SceneConfig(min_objects=6, max_objects=6, floor_prob=1.0)
    scene = sample_scene(np.random.default_rng(5), cfg, held_out=False)
    model, geom_class = build_scene_model(scene)
    assert model.geom("floor").id >= 0 and geom_class[model.geom("table").id] == 0
    for i, obj in enumerate(scene.objects):
        ids = [g for g in range(model.ngeom) if model.geom(g).name.startswith(f"obj{i:02d}/")]
        assert len(ids) == len(obj.parts) and set(geom_class[ids]) == {PIXEL_CLASSES.index(obj.object_class)}
    assert (geom_class > 0).sum() == sum(len(o.parts) for o in scene.objects)
    held = sample_scene(np.random.default_rng(0), cfg, held_out=True)
    held_model, held_class = build_scene_model(held)
    classes = {o.object_class for o in held.objects}
    assert {PIXEL_CLASSES[c] for c in set(held_class.tolist()) - {0}} == classes
    assert held_model.nq == model.nq == 16  # the props are static: only the arms move


@needs_aloha
def test_a_look_at_view_sees_its_object_with_its_class():
    import mujoco

    from geoalign_rl.rendering import mujoco_renderer

    cfg = SceneConfig(min_objects=1, max_objects=1, lookat_prob=1.0, lookat_jitter=0.0, lookat_distance=(0.3, 0.3),
                      lookat_elevation=(-60.0, -60.0))  # fmt: skip
    rng = np.random.default_rng(2)
    scene = sample_scene(rng, cfg, held_out=False)
    model, geom_class = build_scene_model(scene)
    data = mujoco.MjData(model)
    sample_arm_pose(model, data, rng, joint_noise=0.1)
    mujoco.mj_forward(model, data)
    view = sample_view(model, rng, cfg, scene)
    assert view.name == FREE_CAMERA and np.allclose(view.lookat, scene.objects[0].pos)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = view.lookat, view.distance, view.azimuth, view.elevation
    renderer = mujoco_renderer(model, 32, 32)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=cam)
        seg = renderer.render()
    finally:
        renderer.close()
    geom = seg[16, 16, 0]  # the centre pixel is on the object looked at
    assert geom >= 0 and PIXEL_CLASSES[geom_class[geom]] == scene.objects[0].object_class
