"""LIBERO: specs, the evaluation protocol's resets (init states, settle steps), image orientation, state."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.tasks import make_env
from geoalign_rl.envs.libero import SETTLE_STEPS, STATE_LAYOUT, LiberoConfig, flip_image, quat_to_axis_angle

pytest.importorskip("libero.libero")

SPATIAL = "libero_spatial/pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
OBJECT = "libero_object/pick_up_the_alphabet_soup_and_place_it_in_the_basket"


def _reset(env, seed: int) -> TensorDict:
    return env.reset(TensorDict({keys.SEED: torch.tensor([seed])}, []))


@pytest.fixture(scope="module")
def env():
    env = make_env(SPATIAL, image_size=64, max_episode_steps=3)
    yield env
    env.close()


def test_check_env_specs_spatial(env):
    check_env_specs(env)
    assert env.camera_names == ("agentview", "robot0_eye_in_hand")
    assert env.state_layout == STATE_LAYOUT and len(env.state_layout) == 8
    assert env.action_dim == 7
    # the registry's instruction is LIBERO's task.language (what OpenVLA serves), not the BDDL file's
    assert env.instruction == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    td = env.rollout(10)  # budget of 3 policy steps, then truncated
    assert td.shape == (3,) and bool(td["next", keys.TRUNCATED][-1]) and not bool(td["next", keys.TERMINATED].any())
    assert td[keys.image_key("agentview")].shape == (3, 3, 64, 64)


def test_check_env_specs_object():
    env = make_env(OBJECT, image_size=32, cameras=("agentview",), depth=True, max_episode_steps=2)
    try:
        check_env_specs(env)
        assert env.instruction == "pick up the alphabet soup and place it in the basket"
        assert env.max_episode_steps == 2
        depth = env.reset()[keys.depth_key("agentview")]
        assert depth.shape == (32, 32) and 0.1 < float(depth.min()) and float(depth.max()) < 20.0  # metres
    finally:
        env.close()


def test_reset_from_init_state_is_deterministic_per_seed(env):
    a, b, c = _reset(env, 3), _reset(env, 4), _reset(env, 3)
    for key in (keys.STATE, keys.image_key("agentview"), keys.image_key("robot0_eye_in_hand")):
        assert torch.equal(a[key], c[key]), key  # fixtures included: they are drawn from the seed
    assert not torch.equal(a[keys.image_key("agentview")], b[keys.image_key("agentview")])
    assert int(a[keys.SEED]) == 3 and env.last_info["init_state"] == 3
    d = _reset(env, 3 + env.num_init_states)  # the same init state, other fixture draws
    assert env.num_init_states == 50 and env.last_info["init_state"] == 3
    torch.testing.assert_close(a[keys.STATE], d[keys.STATE], atol=1e-4, rtol=0)


def test_settle_steps_run_before_the_policy(env):
    """After reset the sim is settle_steps control periods past the init state, with the gripper open."""
    _reset(env, 5)
    t0 = float(env._init_states[5][0])  # MuJoCo's flattened state starts with its time
    assert env.elapsed_steps == 0
    assert env.sim.data.time - t0 == pytest.approx(SETTLE_STEPS * env._env.env.control_timestep, abs=1e-6)
    state = env.reset()[keys.STATE].numpy()  # seedless reset: still an init state
    assert state[6] > 0.01 and state[7] < -0.01  # fingers apart: -1 opened the gripper


def test_state_is_eef_pos_axis_angle_gripper(env):
    td = _reset(env, 0)
    robot = env._env.env.robots[0]
    sim = env.sim
    eef = sim.data.site_xpos[robot.eef_site_id]
    np.testing.assert_allclose(td[keys.STATE][:3].numpy(), eef, atol=1e-5)
    np.testing.assert_allclose(td[keys.STATE][6:].numpy(), sim.data.qpos[robot._ref_gripper_joint_pos_indexes], atol=1e-4)
    assert float(np.linalg.norm(td[keys.STATE][3:6].numpy())) == pytest.approx(np.pi, abs=0.5)  # gripper points down


def test_images_are_right_side_up(env):
    """The served image matches mujoco.Renderer's (right side up by construction) of the same camera."""
    import mujoco

    td = _reset(env, 0)
    served = td[keys.image_key("agentview")].permute(1, 2, 0).numpy().astype(np.int32)
    model, data = env.sim.model._model, env.sim.data._data
    renderer = mujoco.Renderer(model, 64, 64)
    try:
        renderer.update_scene(data, camera="agentview")
        reference = renderer.render().astype(np.int32)
    finally:
        renderer.close()
    raw = flip_image(served, "vertical")  # undo the env's flip: robosuite's raw image
    errors = {name: np.abs(flip_image(raw, name) - reference).mean() for name in ("vertical", "rotate180", "none")}
    assert errors["vertical"] < 12, errors
    assert errors["vertical"] < 0.5 * min(errors["rotate180"], errors["none"]), errors


def test_config_checks_and_control_mode():
    with pytest.raises(ConfigError, match="image_flip"):
        LiberoConfig(image_flip="horizontal")
    with pytest.raises(ConfigError, match="settle_steps"):
        LiberoConfig(settle_steps=-1)
    with pytest.raises(ConfigError, match="osc_pose"):
        make_env(SPATIAL, control_mode="joint_pos")
    assert LiberoConfig.from_preset("paper").image_size == (224, 224)


def test_quat_to_axis_angle_matches_robosuite():
    from robosuite.utils.transform_utils import quat2axisangle

    for q in np.random.default_rng(0).normal(size=(20, 4)):
        q = q / np.linalg.norm(q)
        np.testing.assert_allclose(quat_to_axis_angle(q), quat2axisangle(q), atol=1e-9)


def test_upstream_libero_gets_a_config_instead_of_a_prompt(tmp_path, monkeypatch):
    """The upstream package calls input() at import without a config: ours is written first."""
    from types import SimpleNamespace

    from geoalign_rl.envs import libero as module

    package = tmp_path / "site" / "libero" / "libero"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("answer = input('Do you want to specify a custom path?')\n")
    monkeypatch.setenv("LIBERO_CONFIG_PATH", "")  # records the real value, restored after the test
    monkeypatch.delenv("LIBERO_CONFIG_PATH")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    module._never_prompt(SimpleNamespace(origin=str(package / "__init__.py")))
    config = tmp_path / "cache" / "geoalign_rl" / "libero" / "config.yaml"
    assert module.os.environ["LIBERO_CONFIG_PATH"] == str(config.parent)
    assert json.loads(config.read_text())["init_states"] == str(package / "init_files")


@pytest.mark.slow
def test_hard_and_soft_resets_give_the_same_episode():
    soft = make_env(SPATIAL, image_size=32, hard_reset=False)
    hard = make_env(SPATIAL, image_size=32, hard_reset=True)
    closing = torch.tensor([0.0] * 6 + [1.0])
    try:
        for env in (soft, hard):  # a first episode that closes the gripper: nothing of it may leak
            _reset(env, 2)
            for _ in range(5):
                env.step(TensorDict({keys.ACTION: closing}, []))
        a, b = _reset(soft, 7), _reset(hard, 7)
        assert torch.equal(a[keys.STATE], b[keys.STATE])
        for action in torch.rand(10, 7) * 2 - 1:
            a = soft.step(a.set(keys.ACTION, action))["next"]
            b = hard.step(b.set(keys.ACTION, action))["next"]
        torch.testing.assert_close(a[keys.STATE], b[keys.STATE], atol=1e-6, rtol=0)
    finally:
        soft.close()
        hard.close()
