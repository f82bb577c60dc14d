"""ManiSkill3 through the wrapper: specs, schema, seeds, calibration, sim state, control modes, cameras.

Each ``gym.make`` takes 5-15 s on CPU, so one module-scoped env serves most tests.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.tasks import make_env
from geoalign_rl.envs.maniskill import CameraPose, ManiSkillConfig

pytest.importorskip("mani_skill")


@pytest.fixture(scope="module")
def env():
    env = make_env(
        "maniskill/PickCube-v1", cameras=("base_camera", "hand_camera"), image_size=64, depth=True
    )
    yield env
    env.close()


def test_check_env_specs(env):
    check_env_specs(env)


def test_schema_and_contract(env):
    td = env.reset()
    assert env.camera_names == ("base_camera", "hand_camera") and env.image_size == (64, 64)
    assert env.action_dim == 7  # pd_ee_delta_pose
    assert len(env.state_layout) == 16 and env.state_layout[:1] == ("panda_joint1",)
    assert env.state_layout[-7:] == ("tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz")
    assert env.max_episode_steps == 100 and "cube" in env.instruction
    for cam in env.camera_names:
        assert td[keys.image_key(cam)].shape == (3, 64, 64) and td[keys.image_key(cam)].dtype == torch.uint8
        depth = td[keys.depth_key(cam)]
        assert depth.dtype == torch.float32 and 0.01 < depth.median() < 3.0  # metres, not millimetres
    assert td[keys.INSTRUCTION] == env.instruction
    assert td[keys.SUCCESS].dtype == torch.bool


def test_state_tcp_matches_the_simulator(env):
    td = env.reset()
    tcp = env._env.unwrapped.agent.tcp.pose.raw_pose[0]
    assert torch.allclose(td[keys.STATE][-7:], tcp)


def test_seed_fixes_the_scene_and_state_round_trips(env):
    env.set_seed(11)
    a = env.reset()
    state = env.get_sim_state()
    env.rand_step(a.clone())
    env.set_seed(11)
    b = env.reset()
    assert torch.equal(a[keys.image_key("base_camera")], b[keys.image_key("base_camera")])
    assert int(a[keys.SEED]) == 11
    env.set_seed(12)
    c = env.reset()
    assert not torch.equal(a[keys.image_key("base_camera")], c[keys.image_key("base_camera")])
    env.set_sim_state(state)
    restored = env._env.unwrapped.get_state_dict()
    for k, v in state["actors"].items():
        assert torch.allclose(restored["actors"][k], v)
    d = env.reset(seed=11)  # the keyword wins over set_seed's count, and passes a TransformedEnv
    assert torch.equal(a[keys.image_key("base_camera")], d[keys.image_key("base_camera")]) and int(d[keys.SEED]) == 11


def test_calibration_and_depth_back_project_onto_the_scene(env):
    env.set_seed(0)
    td = env.reset()
    cube = env._env.unwrapped.cube.pose.p[0].numpy()
    K = td[keys.intrinsic_key("base_camera")].numpy()
    E = td[keys.extrinsic_key("base_camera")].numpy()
    depth = td[keys.depth_key("base_camera")].numpy()
    assert np.allclose(E[3], [0, 0, 0, 1])

    def world(u, v):  # pixel centre (u, v) with its depth -> world point
        ray = np.linalg.inv(K) @ np.array([u + 0.5, v + 0.5, 1.0])
        return (np.linalg.inv(E) @ np.append(ray * depth[v, u], 1.0))[:3]

    p = E @ np.append(cube, 1.0)
    u, v = ((K @ p[:3])[:2] / p[2]).astype(int)
    assert 0 <= u < 64 and 0 <= v < 64
    near_cube = min(np.linalg.norm(world(x, y) - cube) for x in range(u - 2, u + 3) for y in range(v - 2, v + 3))
    assert near_cube < 0.035  # a point of the cube's surface (half size 2 cm)
    table_z = [world(x, 63)[2] for x in range(64)]  # the bottom row sees the table top (z = 0)
    assert abs(np.median(table_z)) < 0.01


def test_control_mode_and_an_added_camera():
    env = make_env(
        "maniskill/PickCube-v1",
        cameras=("base_camera", "side"),
        image_size=32,
        control_mode="pd_ee_delta_pos",
        extra_cameras={"side": CameraPose(eye=(0.0, -0.6, 0.4), target=(0.0, 0.0, 0.05), fov=1.0)},
    )
    try:
        assert env.action_dim == 4
        assert env.camera_names == ("base_camera", "side")
        td = env.rollout(2)
        side = td[keys.image_key("side")]
        assert side.shape == (2, 3, 32, 32) and not torch.equal(side[0], td[keys.image_key("base_camera")][0])
    finally:
        env.close()


def test_random_policy_evaluation_two_cameras_four_episodes(env):
    from geoalign_rl.evaluation import evaluate, summarize

    budget, env.max_episode_steps = env.max_episode_steps, 3  # a short budget keeps it fast
    try:
        records = evaluate(env, None, num_episodes=4, seed=0)
    finally:
        env.max_episode_steps = budget
    assert [r.seed for r in records] == [0, 1, 2, 3] and all(r.steps <= 3 for r in records)
    assert {r.task for r in records} == {"maniskill/PickCube-v1"}
    assert summarize(records)["episodes"] == 4


def test_wrapper_on_a_raw_maniskill_env():
    import gymnasium as gym

    from geoalign_rl.envs.maniskill import ManiSkillWrapper

    raw = gym.make("PushCube-v1", obs_mode="rgb", sim_backend="cpu", render_backend="sapien_cpu",
                   sensor_configs=dict(width=32, height=32))
    env = ManiSkillWrapper(raw, instruction="push it")
    try:
        check_env_specs(env)
        assert env.camera_names == ("base_camera",) and env.max_episode_steps == 50
        with pytest.raises(ConfigError, match="hand_camera needs robot_uids='panda_wristcam'"):
            ManiSkillWrapper(raw, cameras=("base_camera", "hand_camera"))
        with pytest.raises(ConfigError, match="depth=True needs an obs_mode with depth"):
            ManiSkillWrapper(raw, depth=True)
    finally:
        env.close()


def test_bad_settings_are_clear_errors():
    with pytest.raises(ConfigError, match="control_mode"):
        ManiSkillConfig(control_mode="pd_magic")
    with pytest.raises(ConfigError, match="image_size"):
        ManiSkillConfig(image_size=(0, 8))
    with pytest.raises(KeyError, match="close matches"):
        make_env("maniskill/PickCub-v1")


def test_a_state_only_oracle_env_serves_the_true_poses_and_renders_nothing():
    """cameras=() builds ManiSkill without a sensor observation (state_dict); oracle=True appends the cube's
    and the target's positions, read from the simulator, after the 16 robot entries."""
    from geoalign_rl.envs.maniskill import oracle_layout

    env = make_env("maniskill/PushCube-v1", cameras=(), oracle=True, depth=False)
    try:
        check_env_specs(env)
        assert env.camera_names == () and env._env.unwrapped.obs_mode == "state_dict"
        assert env.state_layout[16:] == oracle_layout("PushCube-v1") == (
            "oracle/cube/x", "oracle/cube/y", "oracle/cube/z", "oracle/goal/x", "oracle/goal/y")
        for seed in (3, 4):
            env.set_seed(seed)
            td = env.reset()
            assert keys.IMAGE not in td.keys(include_nested=True)  # no camera, no (empty) image entry
            base = env._env.unwrapped
            state = td[keys.STATE]
            assert state.shape == (21,)
            torch.testing.assert_close(state[16:19], base.obj.pose.p[0])
            torch.testing.assert_close(state[19:], base.goal_region.pose.p[0, :2])
            td = env.rand_step(td)
            torch.testing.assert_close(td["next", *keys.STATE][16:19], base.obj.pose.p[0])
    finally:
        env.close()
    with pytest.raises(ConfigError, match="oracle=True is invalid for 'PegInsertionSide-v1'"):
        oracle_layout("PegInsertionSide-v1")
    with pytest.raises(ConfigError, match="depth"):
        ManiSkillConfig(cameras=(), depth=True)


def _push_episode(env, seed: int, steps: int = 40) -> list[torch.Tensor]:
    """A scripted push (pd_ee_delta_pos): the TCP goes behind the cube, then pushes it to the target.
    Returns the state after every step."""
    td = env.reset(seed=seed)
    at = {name: i for i, name in enumerate(env.state_layout)}
    states = []
    for t in range(steps):
        s = td[keys.STATE]
        tcp = s[[at["tcp_x"], at["tcp_y"], at["tcp_z"]]]
        cube = s[[at["oracle/cube/x"], at["oracle/cube/y"]]]
        goal = s[[at["oracle/goal/x"], at["oracle/goal/y"]]]
        ahead = (goal - cube) / (goal - cube).norm()
        target = torch.cat([(cube - 0.05 * ahead) if t < 25 else goal, torch.tensor([0.02])])
        td[keys.ACTION] = torch.cat([((target - tcp) * 20).clamp(-1, 1), torch.tensor([-1.0])])
        td = env.step(td)["next"]
        states.append(td[keys.STATE].clone())
    return states


@pytest.mark.parametrize("freq", [1, 0])
def test_an_episode_depends_on_its_seed_alone(freq):
    """ManiSkillConfig.reconfiguration_freq=1 (the default) rebuilds the scene at every reset, so a seed's
    episode is the same bit for bit whatever ran before it in the env; ManiSkill's default (0) keeps CPU
    sim state across resets and the same push parts once the TCP touches the cube (the witness that the
    comparison can fail)."""
    options = dict(cameras=(), oracle=True, control_mode="pd_ee_delta_pos", reconfiguration_freq=freq)
    fresh_env, used_env = make_env("maniskill/PushCube-v1", **options), make_env("maniskill/PushCube-v1", **options)
    try:
        fresh = _push_episode(fresh_env, seed=2)
        _push_episode(used_env, seed=1)  # another episode first, with contacts
        after = _push_episode(used_env, seed=2)
    finally:
        fresh_env.close()
        used_env.close()
    same = [torch.equal(a, b) for a, b in zip(fresh, after)]
    assert all(same) == (freq == 1), f"reconfiguration_freq={freq}: first differing step {same.index(False) if False in same else None}"
    for bad in (-1, True, 0.5):
        with pytest.raises(ConfigError, match="reconfiguration_freq"):
            ManiSkillConfig(reconfiguration_freq=bad)
    assert ManiSkillConfig(reconfiguration_freq=None).reconfiguration_freq is None  # the task's own default
