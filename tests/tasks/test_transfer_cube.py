"""Transfer cube: the randomization region and the staged success conditions (gym-aloha's)."""

from __future__ import annotations

import numpy as np
import pytest

from geoalign_rl.tasks import make_env

pytest.importorskip("gym_aloha")


@pytest.fixture(scope="module")
def env():
    env = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",))
    yield env
    env.close()


def test_cube_is_placed_in_gym_alohas_region(env):
    for seed in range(5):
        env.set_seed(seed)
        env.reset()
        x, y, z = env.physics.body_pos("box")
        assert 0.0 <= x <= 0.2 and 0.4 <= y <= 0.6 and z == pytest.approx(0.05)


def _hold(env, side):
    """Puts the cube between ``side``'s fingers (the arms are at their start pose, in the air)."""
    physics = env.physics
    fingers = [physics.data.geom(f"vx300s_{side}/10_{f}_gripper_finger").xpos for f in ("left", "right")]
    physics.set_free_pose("red_box_joint", np.mean(fingers, axis=0))
    physics.forward()
    return env.task.evaluate(physics)


def test_stages_and_success(env):
    env.set_seed(0)
    env.reset()
    for _ in range(5):  # let the cube settle on the table
        env.physics.step(25)
    on_table = env.task.evaluate(env.physics)
    assert on_table["cube_on_table"] and on_table["stage"] == 0 and not on_table["success"]
    lifted = _hold(env, "right")
    assert lifted["right_touch"] and not lifted["cube_on_table"] and lifted["stage"] == 2
    assert not lifted["success"]
    reward_lifted = env.task.compute_normalized_dense_reward(env.physics, lifted)
    handed = _hold(env, "left")
    assert handed["left_touch"] and handed["stage"] == 4 and handed["success"]
    assert env.task.compute_normalized_dense_reward(env.physics, handed) == 1.0 > reward_lifted
