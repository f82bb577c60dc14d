"""GeoAlignConfig.for_env: one call fits a policy config to an ALOHA or ManiSkill env, and the policy runs on it."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import GeoAlignConfig, keys, make_policy
from geoalign_rl.config import ConfigError
from geoalign_rl.envs.aloha import ALOHA_STATE_LAYOUT, AlohaConfig, AlohaEnv
from geoalign_rl.policy.processor import ALOHA_RELATIVE_DIMS
from geoalign_rl.tasks.aloha.transfer_cube import TransferCube


def _one_chunk(cfg: GeoAlignConfig, env) -> torch.Tensor:
    cfg.check_env(env)
    actor = make_policy(cfg)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        chunk = actor(env.reset())[keys.ACTION_CHUNK]
    assert chunk.shape == (cfg.horizon, env.action_dim) and torch.isfinite(chunk).all()
    return chunk


def test_aloha_state_only():
    env = AlohaEnv(TransferCube(), AlohaConfig(cameras=(), max_episode_steps=2))
    try:
        cfg = GeoAlignConfig.for_env(env, "tiny", variant="rgb_only")
        assert (cfg.camera_names, cfg.state_layout, cfg.action_dim) == ((), ALOHA_STATE_LAYOUT, 14)
        assert cfg.processor.relative_action_dims == ALOHA_RELATIVE_DIMS  # no longer passed by hand
        assert cfg.processor.relative_state_index is None and not cfg.oracle_state
        # the paper and cpu presets hold the same representation, and for_env gives it to every preset
        assert GeoAlignConfig.for_env(env, "cpu", variant="rgb_only").processor == GeoAlignConfig.from_preset("cpu").processor
        _one_chunk(cfg, env)
        with pytest.raises(ConfigError, match="at least one camera for variant 'geoalign'"):
            GeoAlignConfig.for_env(env, "tiny")  # the full model needs a camera
    finally:
        env.close()


def test_aloha_two_small_cameras_with_overrides():
    env = AlohaEnv(TransferCube(), AlohaConfig(cameras=("cam_high", "cam_right_wrist"), image_size=(28, 28),
                                               max_episode_steps=2))
    try:
        cfg = GeoAlignConfig.for_env(env, "tiny", variant="geoalign", horizon=6, head={"depth": 1})
        assert (cfg.camera_names, cfg.image_size, cfg.gep.num_views) == (("cam_high", "cam_right_wrist"), (28, 28), 2)
        assert (cfg.horizon, cfg.head.depth, cfg.head.width) == (6, 1, 16)  # overrides win, component dicts merge
        _one_chunk(cfg, env)
        one = GeoAlignConfig.for_env(env, "tiny", camera_names=("cam_high",))
        assert one.camera_names == ("cam_high",) and one.gep.num_views == 1
        with pytest.raises(ConfigError, match=r"cameras \['cam_left_wrist'\] are not served"):
            GeoAlignConfig.for_env(env, "tiny", camera_names=("cam_left_wrist",))
        absolute = GeoAlignConfig.for_env(env, "tiny", processor={"relative_action_dims": ()})
        assert absolute.processor.relative_action_dims == ()  # a given representation replaces the env's
    finally:
        env.close()


def test_aloha_oracle_and_end_effector_actions():
    oracle = AlohaEnv(TransferCube(), AlohaConfig(cameras=(), oracle=True, max_episode_steps=2))
    mocap = AlohaEnv(TransferCube(), AlohaConfig(cameras=(), control_mode="ee_mocap", max_episode_steps=2))
    try:
        cfg = GeoAlignConfig.for_env(oracle, "tiny", variant="rgb_only")
        assert cfg.oracle_state and cfg.state_dim == len(oracle.state_layout) > 14
        assert cfg.processor.relative_action_dims == ALOHA_RELATIVE_DIMS
        _one_chunk(cfg, oracle)
        assert not cfg.oracle_tcp and "oracle_tcp" not in cfg.env_options()
        ee = GeoAlignConfig.for_env(mocap, "tiny", variant="rgb_only")
        assert ee.action_dim == 16 and ee.processor.relative_action_dims == ()  # mocap targets are not joint states
    finally:
        oracle.close()
        mocap.close()


def test_aloha_oracle_tcp_is_in_the_policys_env_options():
    from geoalign_rl.tasks import make_env

    env = AlohaEnv(TransferCube(), AlohaConfig(cameras=(), oracle=True, oracle_tcp=True, max_episode_steps=2))
    try:
        cfg = GeoAlignConfig.for_env(env, "tiny", variant="rgb_only")
        assert cfg.oracle_tcp and cfg.env_options() == {"cameras": (), "image_size": cfg.image_size, "oracle": True,
                                                        "oracle_tcp": True}
        _one_chunk(cfg, env)
    finally:
        env.close()
    again = make_env("aloha/transfer_cube", **cfg.env_options())
    try:
        cfg.check_env(again)  # the same state layout, TCP entries included
    finally:
        again.close()
    with pytest.raises(ConfigError, match="oracle_tcp=True is invalid: expected False without oracle_state=True"):
        GeoAlignConfig.from_preset("tiny", oracle_tcp=True)


def test_an_env_without_the_interface_is_refused():
    with pytest.raises(ConfigError, match="has no attribute"):
        GeoAlignConfig.for_env(object())


@pytest.fixture(scope="module", params=["pd_joint_pos", "pd_ee_delta_pose"])
def push_cube(request):
    pytest.importorskip("mani_skill")
    from geoalign_rl.envs.maniskill import ManiSkillEnv

    env = ManiSkillEnv("PushCube-v1", cameras=("base_camera",), image_size=28, control_mode=request.param,
                       max_episode_steps=2)  # sapien_cpu here; gym.make takes 5-30 s
    yield request.param, env
    env.close()


def test_maniskill_push_cube(push_cube):
    mode, env = push_cube
    cfg = GeoAlignConfig.for_env(env, "tiny")
    assert (cfg.camera_names, cfg.image_size, cfg.gep.num_views) == (("base_camera",), (28, 28), 1)
    assert cfg.state_layout == tuple(env.state_layout) and len(env.action_layout) == env.action_dim == cfg.action_dim
    if mode == "pd_joint_pos":  # 7 absolute arm-joint targets, relative to panda_joint1..7; the gripper absolute
        assert env.action_layout[:7] == env.state_layout[:7] == tuple(f"panda_joint{i}" for i in range(1, 8))
        assert cfg.action_dim == 8 and cfg.processor.relative_action_dims == tuple(range(7))
    else:  # end-effector deltas: nothing relative
        assert cfg.action_dim == 7 and cfg.processor.relative_action_dims == ()
    assert cfg.processor.relative_state_index is None
    _one_chunk(cfg, env)
