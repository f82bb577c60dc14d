"""Transfer cube: gym-aloha's (and ACT's) bimanual transfer-cube task on :class:`AlohaTask`.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",))
    >>> _ = env.set_seed(0); td = env.reset()
    >>> env.last_info["success"], env.last_info["stage"]
    (False, 0)
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geoalign_rl.tasks.aloha.base import TABLE_GEOM, AlohaTask, register_aloha_task
from geoalign_rl.tasks.aloha.experts import (
    CLOSED,
    OPEN,
    ArmScript,
    ScriptedExpert,
    face_yaw,
    heading,
    register_expert,
    top_down_quat,
)

__all__ = ["TransferCube", "TransferCubeExpert"]

CUBE_HALF_SIZE = 0.02  # m
MEET_POINT = (0.0, 0.5, 0.25)  # ACT's scripted meeting point of the two grippers (m)


@register_aloha_task("transfer_cube")
class TransferCube(AlohaTask):
    """Pick up the red cube with the right arm and hand it over to the left arm.

    **Task Description:** a 4 cm red cube lies on the table in front of the right arm. The right
    gripper picks it up and passes it to the left gripper in mid-air.

    **Randomizations:** the cube's position is uniform in x in [0, 0.2] m, y in [0.4, 0.6] m, on
    the table (z = 0.05 m at its centre before it settles), yaw fixed, as in gym-aloha's
    ``sample_box_pose``.

    **Success Conditions:** the left gripper touches the cube and the cube does not touch the
    table (gym-aloha's reward 4 of 4).

    The staged reward follows gym-aloha's stages: 1 right gripper touches the cube, 2 it lifts it
    (no table contact), 3 left gripper touches it, 4 transferred (success); plus a reaching term
    ``1 - tanh(5 d)`` for the right gripper's distance ``d`` to the cube before stage 1. At 20 Hz
    ACT's scripted transfer (8 s) takes 160 steps; the budget is twice that.
    """

    instruction = "pick up the red cube with the right arm and hand it over to the left arm"
    max_episode_steps = 320
    max_dense_reward = 5.0

    def build_scene(self, spec) -> None:
        import mujoco

        body = spec.worldbody.add_body(name="box", pos=[0.2, 0.5, 0.05])
        body.add_freejoint(name="red_box_joint")
        body.add_geom(
            name="red_box",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[CUBE_HALF_SIZE] * 3,
            rgba=[1, 0, 0, 1],
            mass=0.05,
            condim=4,
            solimp=[2, 1, 0.01, 0.5, 2],  # gym-aloha's contact parameters
            solref=[0.01, 1],
            friction=[1, 0.005, 0.0001],
        )

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        pos = rng.uniform([0.0, 0.4, 0.05], [0.2, 0.6, 0.05])
        physics.set_free_pose("red_box_joint", pos)

    def evaluate(self, physics) -> dict[str, Any]:
        contacts = physics.contacts()
        right = self.gripper_touches(physics, "right", "red_box", contacts)
        left = self.gripper_touches(physics, "left", "red_box", contacts)
        on_table = ("red_box", TABLE_GEOM) in contacts
        stage = 0
        if right:
            stage = 1
        if right and not on_table:
            stage = 2
        if left:
            stage = 3
        if left and not on_table:
            stage = 4
        return {
            "success": stage == 4,
            "stage": stage,
            "right_touch": right,
            "left_touch": left,
            "cube_on_table": on_table,
        }

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        if info["stage"] > 0:
            return 1.0 + float(info["stage"])
        d = np.linalg.norm(physics.body_pos("vx300s_right/gripper_link") - physics.body_pos("box"))
        return float(1.0 - np.tanh(5.0 * d))


@register_expert("aloha/transfer_cube")
class TransferCubeExpert(ScriptedExpert):
    """ACT's scripted transfer in the end-effector sim: the right gripper picks the cube top-down and
    carries it to the meeting point; the left gripper comes in level from -x and closes on it.

    The right fingers pinch the cube's +x half (1 cm off centre) so that the left fingers find the -x
    half free; the cube hangs about 3.2 cm below the right TCP once lifted (it slides in the pinch),
    where the left TCP goes. 19 of seeds 0-19 succeed in the end-effector sim.
    """

    GRASP_OFFSET_X = 0.01  # right TCP's x offset from the cube centre (m)
    LEFT_OFFSET_X = -0.015  # left TCP's x offset from the carried cube's centre (m)
    HANG = 0.032  # how far the carried cube's centre is below the right TCP (m)

    def plan(self, sim) -> dict[str, ArmScript]:
        box = sim.physics.body_pos("box")
        meet = np.asarray(MEET_POINT)
        right = ArmScript(*sim.tcp_pose("right"))
        grasp = box + [self.GRASP_OFFSET_X, 0.0, 0.0]
        right.move(1.5, grasp + [0, 0, 0.08], top_down_quat(face_yaw(heading("right", box), 0.0)), gripper=OPEN)
        right.move(0.8, grasp)
        right.hold(0.6, gripper=CLOSED).hold(0.2)
        right.move(0.8, grasp + [0, 0, 0.08])
        right.move(1.2, meet + [self.GRASP_OFFSET_X, 0.0, 0.0])
        right.hold(4.0)
        left = ArmScript(*sim.tcp_pose("left"))
        cube = meet - [0.0, 0.0, self.HANG]  # where the carried cube's centre ends up
        left.hold(2.0)
        left.move(2.0, cube + [-0.12, 0.0, 0.0], top_down_quat(0.0, pitch=0.0), gripper=OPEN)  # level, facing +x
        left.move(1.0, cube + [self.LEFT_OFFSET_X, 0.0, 0.0])
        left.hold(0.6, gripper=CLOSED).hold(1.0)
        return {"right": right, "left": left}
