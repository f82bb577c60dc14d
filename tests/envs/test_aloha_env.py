"""ALOHA on MuJoCo: specs, state/action layout, 20 Hz, cameras and calibration, seeds, mocap variant."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.tasks import make_env
from geoalign_rl.envs.aloha import ALOHA_STATE_LAYOUT, START_ARM_POSE, normalize_gripper

pytest.importorskip("gym_aloha")


@pytest.fixture(scope="module")
def env():
    env = make_env("aloha/transfer_cube", image_size=(48, 64), depth=True, max_episode_steps=50)
    yield env
    env.close()


def test_check_env_specs_joint_and_mocap(env):
    check_env_specs(env)
    mocap = make_env("aloha/transfer_cube", image_size=16, control_mode="ee_mocap")
    try:
        check_env_specs(mocap)
        assert mocap.action_dim == 16
    finally:
        mocap.close()


def test_contract_attributes(env):
    assert env.camera_names == ("cam_high", "cam_left_wrist", "cam_right_wrist")
    assert env.image_size == (48, 64)
    assert env.state_layout == ALOHA_STATE_LAYOUT and len(env.state_layout) == 14
    assert env.action_dim == 14
    assert "cube" in env.instruction
    assert env.n_substeps == 25  # 20 Hz on a 2 ms physics timestep
    spec = env.full_done_spec
    assert set(spec.keys()) == {keys.DONE, keys.TERMINATED, keys.TRUNCATED}


def test_control_rate_is_configurable():
    fast = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), control_hz=50.0)
    assert fast.n_substeps == 10  # gym-aloha's 50 Hz
    fast.close()
    with pytest.raises(ConfigError, match="control_hz"):
        make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), control_hz=33.0)


def test_paper_preset_serves_224_pixel_views():
    env = make_env("aloha/transfer_cube", preset="paper", cameras=("cam_high",))
    assert env.image_size == (224, 224) and env.n_substeps == 25
    assert env.reset()[keys.image_key("cam_high")].shape == (3, 224, 224)
    env.close()


def test_initial_state_is_the_start_pose(env):
    td = env.reset()
    state = td[keys.STATE].numpy()
    start = np.asarray(START_ARM_POSE)
    np.testing.assert_allclose(state[:6], start[:6], atol=1e-5)
    np.testing.assert_allclose(state[6], normalize_gripper(start[6]), atol=1e-5)
    np.testing.assert_allclose(state[7:13], start[8:14], atol=1e-5)


def test_actions_are_absolute_joint_positions(env):
    td = env.reset()
    target = td[keys.STATE].clone()
    target[0] += 0.3  # left waist
    target[7] -= 0.3  # right waist
    for _ in range(20):
        td = env.step(td.set(keys.ACTION, target))["next"]
    state = td[keys.STATE]
    assert abs(state[0] - target[0]) < 0.03 and abs(state[7] - target[7]) < 0.03


def test_seed_fixes_the_scene(env):
    def cube_after_reset(seed):
        env.set_seed(seed)
        env.reset()
        return env.physics.body_pos("box")

    a, b, c = cube_after_reset(3), cube_after_reset(3), cube_after_reset(4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    td = env.reset(env.reset().empty().set(keys.SEED, torch.tensor([3])))
    assert int(td[keys.SEED]) == 3
    np.testing.assert_array_equal(env.physics.body_pos("box"), a)


def test_the_seed_keyword_reaches_the_env_through_a_transformed_env(env):
    from tensordict import TensorDict
    from torchrl.envs import StepCounter, TransformedEnv

    env.set_seed(None)
    env.reset(seed=3)
    a = env.physics.body_pos("box").copy()
    wrapped = TransformedEnv(env, StepCounter())
    td = wrapped.reset(seed=3)
    assert int(td[keys.SEED]) == 3 and int(td["step_count"]) == 0
    np.testing.assert_array_equal(env.physics.body_pos("box"), a)
    # TorchRL's TransformedEnv drops a keys.SEED entry of the reset tensordict (it keeps reset and
    # state keys only): why the keyword exists. Should TorchRL change that, this test says so.
    td = wrapped.reset(TensorDict({keys.SEED: torch.tensor([3])}, []))
    assert int(td[keys.SEED]) == -1
    with pytest.raises(ValueError, match=r"seed=-2 is invalid"):
        env.reset(seed=-2)


def test_cam_high_is_gym_alohas_top_camera(env):
    import mujoco

    td = env.reset()
    renderer = mujoco.Renderer(env.physics.model, 48, 64)
    try:
        renderer.update_scene(env.physics.data, camera="top")
        top = torch.from_numpy(renderer.render()).permute(2, 0, 1)
    finally:
        renderer.close()
    assert torch.equal(td[keys.image_key("cam_high")], top)
    assert not torch.equal(td[keys.image_key("cam_high")], td[keys.image_key("cam_left_wrist")])


def test_calibration_projects_the_cube_onto_its_pixels_and_depth(env):
    env.set_seed(0)
    td = env.reset()
    cam = "cam_high"
    image = td[keys.image_key(cam)].numpy().astype(int)
    red = (image[0] > 150) & (image[1] < 60) & (image[2] < 60)
    assert red.sum() > 3, "the red cube is not visible in cam_high"
    v, u = np.nonzero(red)
    K, E = td[keys.intrinsic_key(cam)].numpy(), td[keys.extrinsic_key(cam)].numpy()
    p_cam = E @ np.append(env.physics.body_pos("box"), 1.0)
    uvw = K @ p_cam[:3]
    assert abs(uvw[0] / uvw[2] - u.mean()) < 2.0 and abs(uvw[1] / uvw[2] - v.mean()) < 2.0
    depth = td[keys.depth_key(cam)].numpy()
    # The cube's top face is 2 cm nearer than its centre along the (mostly downward) view.
    assert abs(np.median(depth[red]) - p_cam[2]) < 0.04


def test_fast_render_settings_are_the_default(env):
    model = env.physics.model
    assert model.vis.quality.offsamples == 0 and not model.light_castshadow.any()
    slow = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), fast_render=False)
    assert slow.physics.model.vis.quality.offsamples == 4 and slow.physics.model.light_castshadow.any()
    slow.close()


def test_mocap_variant_follows_the_mocap_target():
    env = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), control_mode="ee_mocap")
    try:
        assert np.all(env.physics.model.eq_data[:, 10] == 10.0)  # the MuJoCo >= 3 weld fix
        td = env.reset()
        pos, quat = env.tcp_pose("left")
        rpos, rquat = env.tcp_pose("right")
        target = pos + np.array([0.0, 0.0, 0.05])
        action = torch.tensor(np.concatenate([target, quat, [0.0], rpos, rquat, [0.0]]), dtype=torch.float32)
        for _ in range(10):
            td = env.step(td.set(keys.ACTION, action))["next"]
        moved, _ = env.tcp_pose("left")
        still, _ = env.tcp_pose("right")
        assert np.linalg.norm(moved - target) < 0.01  # follows the mocap
        assert np.linalg.norm(still - rpos) < 0.01  # a held target holds the arm
    finally:
        env.close()


def test_divergence_truncates_the_episode(env):
    td = env.reset()
    env.physics.data.qvel[:] = 1e12
    out = env.step(td.set(keys.ACTION, td[keys.STATE]))["next"]
    assert bool(out[keys.TRUNCATED]) and not bool(out[keys.TERMINATED])
    assert env.last_info["physics_diverged"]


def test_policy_expectations_are_checked_against_the_env(env):
    from geoalign_rl.envs import check_env_compatible

    check_env_compatible(env, cameras=env.camera_names, image_size=(48, 64), state_dim=14, action_dim=14)
    with pytest.raises(ConfigError, match=r"cameras \('cam_high',\) but the env serves \('cam_high', 'cam_left_wrist'"):
        check_env_compatible(env, cameras=("cam_high",))
    with pytest.raises(ConfigError, match="state_dim 16 but the env serves 14"):
        check_env_compatible(env, state_dim=16)


def test_unknown_camera_is_a_clear_error():
    with pytest.raises(ConfigError, match="camera 'cam_nope' is not in the model"):
        make_env("aloha/transfer_cube", image_size=16, cameras=("cam_nope",))


def test_camera_zoom_serves_the_center_crop_of_a_larger_render_and_its_intrinsics():
    """cam_high zoomed 2x at 32x32 shows what a 64x64 render shows in its central 32x32 window."""
    zoomed = make_env("aloha/transfer_cube", image_size=32, cameras=("cam_high", "cam_right_wrist"),
                      camera_zoom={"cam_high": 2}, depth=False)
    plain = make_env("aloha/transfer_cube", image_size=64, cameras=("cam_high", "cam_right_wrist"), depth=False)
    try:
        seed = zoomed.reset().empty().set(keys.SEED, torch.tensor([3]))
        a, b = zoomed.reset(seed.clone()), plain.reset(seed.clone())
        np.testing.assert_array_equal(zoomed.physics.body_pos("box"), plain.physics.body_pos("box"))  # one scene
        assert zoomed.camera_zoom == {"cam_high": 2.0} and plain.camera_zoom == {}
        crop = b[keys.image_key("cam_high")][:, 16:48, 16:48].int()
        differ = (a[keys.image_key("cam_high")].int() - crop).abs().amax(0) > 8
        assert differ.float().mean() < 0.05  # the same pixels up to rasterization at the edges
        wrist = torch.nn.functional.avg_pool2d(b[keys.image_key("cam_right_wrist")].float(), 2)
        assert (a[keys.image_key("cam_right_wrist")].float() - wrist).abs().mean() < 12  # not zoomed
        # The zoomed camera's focal length in pixels is that of the 64-pixel render: 2x the unzoomed 32-pixel one.
        f_zoom = a[keys.intrinsic_key("cam_high")][0, 0]
        assert torch.isclose(f_zoom, b[keys.intrinsic_key("cam_high")][0, 0], rtol=1e-4)
        assert torch.isclose(a[keys.intrinsic_key("cam_right_wrist")][0, 0] * 2,
                             b[keys.intrinsic_key("cam_right_wrist")][0, 0], rtol=1e-4)
    finally:
        zoomed.close(), plain.close()


@pytest.mark.parametrize("zoom, match", [({"cam_left_wrist": 2.0}, "served cameras"),
                                         ({"cam_high": 0.0}, "positive zoom factor")])
def test_camera_zoom_of_an_unserved_camera_or_a_bad_factor_is_a_clear_error(zoom, match):
    with pytest.raises(ConfigError, match=match):
        make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), camera_zoom=zoom)


def test_oracle_state_holds_each_objects_pose_and_yaw_harmonics():
    from geoalign_rl.envs.aloha import ORACLE_COORDINATES
    from geoalign_rl.tasks.aloha._suite import quat_yaw

    env = make_env("aloha/plate_top", oracle=True, cameras=())
    try:
        env.set_seed(3)
        td = env.reset()
        layout = env.state_layout
        state = td.get(keys.STATE).numpy()
        assert state.shape == (len(layout),) and layout[: len(ALOHA_STATE_LAYOUT)] == ALOHA_STATE_LAYOUT
        # the round plate (axisymmetric) has its position only: its yaw would be a random number per episode
        assert [n for n in layout if n.startswith("oracle/plate/")] == [f"oracle/plate/joint/{c}" for c in "xyz"]
        np.testing.assert_allclose(state[[layout.index(f"oracle/plate/joint/{c}") for c in "xyz"]],
                                   env.physics.body_pos("plate"), atol=1e-5)
        for body in ("block",):
            entry = {c: state[layout.index(f"oracle/{body}/joint/{c}")] for c in ORACLE_COORDINATES}
            np.testing.assert_allclose([entry[c] for c in "xyz"], env.physics.body_pos(body), atol=1e-5)
            yaw = quat_yaw([entry[c] for c in ("qw", "qx", "qy", "qz")])
            for k in (1, 2, 4):  # a box's grasp repeats every 90 deg: cos/sin(4 yaw) are continuous in it
                np.testing.assert_allclose(
                    [entry[f"cos{k}yaw"], entry[f"sin{k}yaw"]], [np.cos(k * yaw), np.sin(k * yaw)], atol=1e-5
                )
    finally:
        env.close()


def test_oracle_tcp_appends_each_arms_fingertip_point_after_the_poses():
    from geoalign_rl.tasks.aloha._suite import GeometryTask

    plain = make_env("aloha/plate_top", oracle=True, cameras=())
    env = make_env("aloha/plate_top", oracle=True, oracle_tcp=True, cameras=())
    try:
        names = tuple(f"oracle/tcp_{side}/{c}" for side in ("left", "right") for c in "xyz")
        assert env.state_layout == plain.state_layout + names
        td, ref = env.reset(seed=3), plain.reset(seed=3)
        n = len(plain.state_layout)
        torch.testing.assert_close(td[keys.STATE][:n], ref[keys.STATE])  # the rest is unchanged
        for _ in range(3):  # the arms move: the entries follow the gripper links
            target = td[keys.STATE][:14].clone()
            target[[0, 7]] += 0.2
            td = env.step(td.set(keys.ACTION, target))["next"]
        tcp = td[keys.STATE][n:].numpy().reshape(2, 3)
        for i, side in enumerate(("left", "right")):
            np.testing.assert_allclose(tcp[i], GeometryTask.tcp(env.physics, side), atol=1e-6)
        assert np.all(np.isfinite(tcp)) and tcp[0, 0] < 0 < tcp[1, 0]  # the left arm is at -x, the right at +x
    finally:
        env.close()
        plain.close()
    with pytest.raises(ConfigError, match="oracle_tcp=True is invalid: expected False without oracle=True"):
        make_env("aloha/plate_top", oracle_tcp=True, cameras=())


def test_the_solid_table_stops_a_pressed_block_and_changes_nothing_else():
    """gym-aloha's 3 cm table slab lets a block pressed with 200 N through (it falls forever: seen in a
    policy's rollout); the solid base under it holds the block, and an expert episode, which presses
    nothing that hard, gives the same states and images bit for bit with and without it."""
    import mujoco

    from geoalign_rl.tasks.aloha.experts import get_expert

    expert = get_expert("aloha/plate_top")
    try:
        actions, _ = expert.joint_trajectory(seed=0)
    finally:
        expert.close()
    runs, lowest = [], []
    for solid in (True, False):
        env = make_env("aloha/plate_top", oracle=True, cameras=("cam_high",), image_size=32, solid_table=solid)
        try:
            td = env.reset(seed=0)
            states, images = [td[keys.STATE].clone()], [td[keys.image_key("cam_high")].clone()]
            for a in actions[:60]:
                td = env.step(td.set(keys.ACTION, torch.as_tensor(a, dtype=torch.float32)))["next"]
                states.append(td[keys.STATE].clone())
                images.append(td[keys.image_key("cam_high")].clone())
            runs.append((torch.stack(states), torch.stack(images)))
            env.reset(seed=0)
            model, data = env.physics.model, env.physics.data
            block = model.body("block").id
            for _ in range(300):
                data.xfrc_applied[block, 2] = -200.0  # newtons, down: a gripper pressing hard
                mujoco.mj_step(model, data)
            lowest.append(float(data.xpos[block, 2]))
        finally:
            env.close()
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    assert lowest[0] > -0.05  # held in the table (its top 5 mm below the surface)
    assert lowest[1] < -1.0  # through gym-aloha's slab, falling


def test_render_every_serves_the_last_frames_between_renders_and_changes_nothing_else():
    """render_every=3 renders at episode steps 0, 3, 6, ...: those frames equal an every-step env's, the
    steps between serve the last ones (wrist camera calibration included), and states and rewards stay."""
    options = dict(image_size=16, cameras=("cam_high", "cam_left_wrist"), max_episode_steps=7)
    every, sparse = make_env("aloha/transfer_cube", **options), make_env("aloha/transfer_cube", render_every=3, **options)
    runs = []
    for env in (every, sparse):
        env.set_seed(4)
        td = env.reset()
        frames = [td.select(keys.IMAGE, keys.CAMERA).clone()]
        states, rewards = [td[keys.STATE].clone()], []
        for t in range(7):
            td = env.step(td.set(keys.ACTION, states[0] + 0.1 * (t % 3)))["next"]
            frames.append(td.select(keys.IMAGE, keys.CAMERA).clone())
            states.append(td[keys.STATE].clone())
            rewards.append(td[keys.REWARD].clone())
            if t == 4:  # a reset mid-way renders again (its step counter restarts)
                env.set_seed(5)
                td = env.reset()
                frames.append(td.select(keys.IMAGE, keys.CAMERA).clone())
        runs.append((frames, states, rewards))
        env.close()
    (frames_a, states_a, rewards_a), (frames_b, states_b, rewards_b) = runs
    assert all(torch.equal(a, b) for a, b in zip(states_a, states_b)) and len(states_a) == 8
    assert all(torch.equal(a, b) for a, b in zip(rewards_a, rewards_b))
    for i in (0, 3, 6):  # episode steps 0 and 3, then the second episode's step 0
        assert (frames_a[i] == frames_b[i]).all()
    for i, last in ((1, 0), (2, 0), (4, 3), (5, 3), (7, 6), (8, 6)):
        assert (frames_b[i] == frames_b[last]).all(), i
    assert not (frames_a[2] == frames_a[0]).all()  # the arms moved: every-step frames change
    with pytest.raises(ConfigError, match="render_every"):
        make_env("aloha/transfer_cube", render_every=0, **options)


def test_perturbed_starts_move_the_arms_and_keep_the_seeds_scene():
    """start_pose_noise: the arm joints start off the fixed pose, the objects where the seed puts them
    without it, the grippers as always; the same seed gives the same start; a bad std is named."""
    envs = [make_env("aloha/transfer_cube", oracle=True, cameras=(), start_pose_noise=noise) for noise in (0.0, 0.1)]
    try:
        states = []
        for env in envs + [envs[1]]:
            env.set_seed(3)
            states.append(env.reset().get(keys.STATE).numpy())
        fixed, moved, again = states
        arms = [i for i, n in enumerate(ALOHA_STATE_LAYOUT) if "gripper" not in n]
        grippers = [i for i, n in enumerate(ALOHA_STATE_LAYOUT) if "gripper" in n]
        assert np.abs(moved[arms] - fixed[arms]).max() > 0.02
        np.testing.assert_allclose(moved[grippers], fixed[grippers], atol=1e-6)
        np.testing.assert_array_equal(moved[14:], fixed[14:])  # the cube's pose
        np.testing.assert_array_equal(moved, again)
    finally:
        for env in envs:
            env.close()
    with pytest.raises(ConfigError, match="start_pose_noise=-0.1 is invalid: expected a std in"):
        make_env("aloha/transfer_cube", cameras=(), start_pose_noise=-0.1)
