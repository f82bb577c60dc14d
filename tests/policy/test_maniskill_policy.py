"""A GeoAlign policy driving a ManiSkill3 env through the evaluation Collector (PushCube, CPU render).

The first default-run test in which the whole actor (GEP, aligner, semantic encoder, flow head,
replanning) acts in a simulator rather than the toy env: a tiny-preset policy whose config is read off
the env (its camera, image size, state layout and action dim), one short episode, run once per module.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from geoalign_rl import keys, make_policy
from geoalign_rl.evaluation import EvaluationConfig, evaluate
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.replanning import ReplanningPolicy

pytest.importorskip("mani_skill")

TASK = "maniskill/PushCube-v1"
MAX_STEPS = 5
IMAGE_SIZE = 28


def config_for(env, **overrides):
    """The tiny policy with the env's interface: cameras, image size, state and action dims, absolute actions."""
    return tiny_config(camera_names=env.camera_names, image_size=env.image_size, state_dim=len(env.state_layout),
                       action_dim=env.action_dim, processor={"relative_action_dims": ()},
                       gep={"num_views": len(env.camera_names)}, **overrides)


@pytest.fixture(scope="module")
def episode():
    """One evaluated episode of a tiny geoalign policy, with what its GEP stage saw and the actions it sent."""
    from geoalign_rl.tasks import make_env

    env = make_env(TASK, cameras=("base_camera",), image_size=IMAGE_SIZE)  # sapien_cpu; PushCube's panda has no wrist camera
    try:
        cfg = config_for(env)
        cfg.check_env(env)
        torch.manual_seed(0)
        actor = make_policy(cfg, variant="geoalign")
        gep_calls, actions = [], []
        actor.stage("gep").register_forward_hook(lambda m, args, out: gep_calls.append((args, out)))
        policy = ReplanningPolicy(actor)
        policy.register_forward_hook(lambda m, args, out: actions.append(out[keys.ACTION].clone()))
        with torch.inference_mode():
            records = evaluate(env, policy, num_episodes=1, seed=0, config=EvaluationConfig(max_steps=MAX_STEPS))
        yield SimpleNamespace(env=env, cfg=cfg, records=records, gep_calls=gep_calls, actions=actions)
    finally:
        env.close()


def test_one_episode_record(episode):
    (record,) = episode.records
    assert (record.task, record.seed, record.steps) == (TASK, 0, MAX_STEPS)
    assert isinstance(record.success, bool) and record.wall_time > 0
    assert math.isfinite(record.episode_return) and math.isfinite(record.max_reward)
    assert record.max_reward >= record.episode_return / MAX_STEPS  # the peak is at least the mean reward


def test_the_gep_branch_ran_on_the_env_camera(episode):
    cfg, calls = episode.cfg, episode.gep_calls
    assert len(calls) >= math.ceil(MAX_STEPS / cfg.replan_every)  # at least one GEP pass per replan
    for (images,), (features, phi) in calls:  # the gep stage reads one image per camera
        assert images.dtype == torch.uint8 and images.shape[-3:] == (3, IMAGE_SIZE, IMAGE_SIZE)
        assert features.shape[-4:] == (1, 96, 4, 4) and phi.shape[-2:] == (16, cfg.gep.d_g)  # 28 px -> 4x4 cells
        assert torch.isfinite(features).all() and features.std() > 0
    assert not torch.equal(calls[0][0][0], calls[-1][0][0])  # the scene changed between replans


def test_actions_have_the_env_action_shape(episode):
    spec = episode.env.action_spec
    assert spec.shape == (7,) and torch.equal(spec.space.low, -torch.ones(7)) and torch.equal(spec.space.high, torch.ones(7))
    assert len(episode.actions) >= MAX_STEPS
    assert all(a.shape == (7,) and torch.isfinite(a).all() for a in episode.actions)


@pytest.mark.xfail(strict=True, reason="nothing keeps the policy's actions inside env.action_spec: the flow head's "
                   "chunk goes out unclipped (an untrained tiny policy sends |a| > 3 to pd_ee_delta_pose, whose "
                   "[-1, 1] box ManiSkill then clips silently, so the logged action is not the executed one)")
def test_actions_are_inside_the_env_action_bounds(episode):
    spec = episode.env.action_spec
    assert all(spec.is_in(a) for a in episode.actions), [a.abs().max().item() for a in episode.actions]
