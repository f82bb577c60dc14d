"""The ALOHA geometry suite: every task resets, steps, renders and scores; success on constructed states;
the scripted experts' demonstrations replay to success in the joint-space env."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from geoalign_rl import keys
from geoalign_rl.tasks import make_env
from geoalign_rl.tasks.registry import BENCHMARK_SUITES, get_task

SUITE = tuple(BENCHMARK_SUITES["aloha_geometry"])  # the paper's eight tasks
CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")


def _env(task_id, **kw):
    kw.setdefault("image_size", 16)
    kw.setdefault("cameras", ("cam_high",))
    kw.setdefault("camera_params", False)
    return make_env(task_id, **kw)


def _settle(env, steps=400):
    env.physics.step(steps)
    env.physics.forward()
    return env.task.evaluate(env.physics)


@pytest.mark.parametrize("task_id", SUITE)
def test_smoke_reset_step_render_score(task_id):
    spec = get_task(task_id)
    assert spec.instruction and spec.cameras == CAMERAS and spec.max_episode_steps >= 200
    env = _env(task_id, cameras=CAMERAS, max_episode_steps=3)
    try:
        env.set_seed(0)
        td = env.reset()
        assert td[keys.INSTRUCTION] == spec.instruction
        # Hold the start pose (the 14-D action is laid out like the state): random absolute joint targets
        # can make gym-aloha's arms diverge, which ends the episode early at random (a flaky test).
        hold = TensorDictModule(torch.clone, in_keys=[keys.STATE], out_keys=[keys.ACTION])
        rollout = env.rollout(3, policy=hold, tensordict=td, auto_reset=False)
        assert rollout.shape == (3,)
        for cam in CAMERAS:
            image = rollout["next", *keys.image_key(cam)]
            assert image.dtype == torch.uint8 and image.shape == (3, 3, 16, 16) and image.float().std() > 0
        reward = rollout["next", keys.REWARD]
        assert ((reward >= 0) & (reward <= 1)).all()
        assert not rollout["next", keys.SUCCESS].any()
        assert bool(rollout["next", keys.TRUNCATED][-1])
        info = env.last_info
        assert info["success"] is False and len(info) > 2  # success and its components
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ["aloha/transparent_bottle", "aloha/plate_left"])
def test_same_seed_same_scene(task_id):
    env = _env(task_id)
    try:
        poses = []
        for seed in (5, 5, 6):
            env.set_seed(seed)
            env.reset()
            poses.append(env.physics.data.qpos.copy())
        assert np.allclose(poses[0], poses[1]) and not np.allclose(poses[0], poses[2])
    finally:
        env.close()


def test_randomization_spans_the_region():
    env = _env("aloha/tape_roll_insertion")
    try:
        xy = []
        for seed in range(20):
            env.set_seed(seed)
            env.reset()
            xy.append(env.physics.body_pos("small_roll")[:2])
        xy = np.array(xy)
        span = xy.max(0) - xy.min(0)
        assert (span > 0.1).all() and (span <= 0.2 + 1e-6).all(), span
    finally:
        env.close()


def test_bottle_success_needs_the_cube_inside():
    env = _env("aloha/transparent_bottle")
    try:
        env.set_seed(0)
        env.reset()
        physics = env.physics
        bottle = physics.body_pos("bottle")
        physics.set_free_pose("ice_cube/joint", bottle + [0.0, 0.0, 0.06])
        info = _settle(env)
        assert info["success"] and info["cube_inside"] and info["released"]
        assert env.task.compute_normalized_dense_reward(physics, info) == 1.0
        physics.set_free_pose("ice_cube/joint", bottle + [0.08, 0.0, 0.02])  # next to the bottle
        info = _settle(env)
        assert not info["success"] and not info["cube_inside"]
        assert env.task.compute_normalized_dense_reward(physics, info) < 0.25
    finally:
        env.close()


def test_tape_roll_success_needs_the_inner_opening():
    env = _env("aloha/tape_roll_insertion")
    try:
        env.set_seed(0)
        env.reset()
        physics = env.physics
        big = physics.body_pos("big_roll")
        physics.set_free_pose("small_roll/joint", big + [0.005, 0.0, 0.003])
        assert _settle(env)["success"]
        physics.set_free_pose("small_roll/joint", big + [0.05, 0.0, 0.04])  # resting across the big roll's wall
        info = _settle(env)
        assert not info["inside_opening"] and not info["success"]
        physics.set_free_pose("small_roll/joint", big + [0.15, 0.0, 0.003])  # beside it
        assert not _settle(env)["success"]
    finally:
        env.close()


@pytest.mark.parametrize("relation", ["front", "behind", "left", "right", "top"])
def test_plate_relation_regions(relation):
    from geoalign_rl.tasks.aloha import plate_relations
    from geoalign_rl.tasks.aloha.objects import BLOCK_HALF

    env = _env(f"aloha/plate_{relation}")
    try:
        env.set_seed(0)
        env.reset()
        physics, task = env.physics, env.task
        plate = physics.body_pos("plate")
        physics.set_free_pose("block/joint", task.target(plate) + [0, 0, 0.004])
        info = _settle(env)
        assert info["success"], info
        for other in plate_relations.RELATIONS:  # the block put where another relation wants it fails this one
            if other == relation:
                continue
            physics.set_free_pose("plate/joint", plate)
            other_task = getattr(plate_relations, f"Plate{other.capitalize()}")()
            physics.set_free_pose("block/joint", other_task.target(plate) + [0, 0, 0.004])
            info = _settle(env)
            assert not info["success"], (other, info)
        physics.set_free_pose("block/joint", plate + [0.3, 0.3, BLOCK_HALF])  # far away
        assert not _settle(env)["in_region"]
    finally:
        env.close()


def test_clear_tape_needs_lifting_and_holding():
    from geoalign_rl.tasks.aloha.objects import COVERED_BOX

    env = _env("aloha/clear_tape")
    try:
        env.set_seed(0)
        env.reset()
        assert not _settle(env, 100)["success"]  # lying in the box
        physics = env.physics
        box = physics.body_pos("box")
        # above the box but not held: it falls back, and is never pinched
        physics.set_free_pose("tape/joint", box + [0.3, 0.0, COVERED_BOX.top + 0.05])
        physics.forward()
        info = env.task.evaluate(physics)
        assert info["lifted"] and not info["pinched"] and not info["success"]
    finally:
        env.close()


def _replay(task_id, seed):
    from geoalign_rl.tasks.aloha.experts import get_expert

    expert = get_expert(task_id)
    env = _env(task_id)
    try:
        actions, ee_info = expert.joint_trajectory(seed)
        assert actions.shape[1] == 14 and np.isfinite(actions).all()
        env.set_seed(seed)
        td = env.reset()
        expert.reset()
        rollout = env.rollout(env.max_episode_steps, policy=expert, tensordict=td, auto_reset=False)
        return ee_info, rollout
    finally:
        expert.close()
        env.close()


def test_clear_tape_expert_replays_to_success():
    ee_info, rollout = _replay("aloha/clear_tape", 0)
    assert ee_info["success"]
    assert bool(rollout["next", keys.SUCCESS][-1]) and bool(rollout["next", keys.TERMINATED][-1])
    assert rollout.shape[0] < get_task("aloha/clear_tape").max_episode_steps / 2


@pytest.mark.slow
@pytest.mark.parametrize("task_id", SUITE)
def test_expert_replays_to_success(task_id):
    ee_info, rollout = _replay(task_id, 1)
    assert ee_info["success"] and bool(rollout["next", keys.SUCCESS][-1])


def test_expert_lookup_error_names_the_tasks():
    from geoalign_rl.tasks.aloha.experts import get_expert

    with pytest.raises(KeyError, match="aloha/plate_top"):
        get_expert("aloha/plate_tpo")
