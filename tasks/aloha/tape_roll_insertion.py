"""Tape-roll insertion: place the small tape roll inside the inner opening of the big tape roll.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/tape_roll_insertion", image_size=16, cameras=("cam_high",))
    >>> _ = env.set_seed(0); td = env.reset()
    >>> env.last_info["success"], env.last_info["inside_opening"]
    (False, False)
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geoalign_rl.tasks.aloha._suite import SPAWN_CLEARANCE, GeometryTask, yaw_quat
from geoalign_rl.tasks.aloha.base import register_aloha_task
from geoalign_rl.tasks.aloha.experts import ArmScript, ScriptedExpert, register_expert, ring_pinch
from geoalign_rl.tasks.aloha.objects import BIG_TAPE_ROLL, SMALL_TAPE_ROLL, STIFF_CONTACT, ring_body

__all__ = ["TapeRollInsertion", "TapeRollInsertionExpert"]

SMALL_RGBA = (0.95, 0.62, 0.18, 1)  # orange paper tape
BIG_RGBA = (0.25, 0.45, 0.85, 1)  # blue duct tape


@register_aloha_task("tape_roll_insertion")
class TapeRollInsertion(GeometryTask):
    """Place the small tape roll inside the big tape roll.

    **Task Description:** two annular tape rolls lie flat on the table, a small one (5.6 cm
    across, 3.2 cm hole) and a big one (11.6 cm across, 8.4 cm hole). One arm pinches the small
    roll's wall, carries it over the big roll and lowers it into the big roll's opening (1.4 cm
    radial clearance). Both rolls are rings of convex boxes, so the opening is real free space.

    **Randomizations:** both rolls are placed uniformly in the 20 cm x 20 cm square centred at
    (0, 0.5), at least 12 cm apart (centres), both yaws uniform in [-pi, pi) (the rolls are round).

    **Success Conditions:** the small roll's centre is inside the big roll's opening (horizontal
    distance to its axis below the big inner radius minus the small outer radius, plus 3 mm for
    touching the inner wall), its bottom is below the big roll's top (it is in the opening, not on
    the rim), no finger touches it, and it is at rest.

    Staged dense reward (max 4): reach ``1 - tanh(10 d)``; +1 grasped; +1 carried over the opening
    (``1 - tanh(10 d_xy)``); +1 released inside at rest (success).
    """

    instruction = "place the small tape roll inside the big tape roll"
    axisymmetric = ("small_roll", "big_roll")  # the oracle gives their position only
    max_episode_steps = 300  # the expert takes about 150 steps at 20 Hz
    max_dense_reward = 4.0

    def props(self) -> list[str]:
        return [
            ring_body("big_roll", BIG_TAPE_ROLL, rgba=BIG_RGBA, contact=STIFF_CONTACT),
            ring_body("small_roll", SMALL_TAPE_ROLL, rgba=SMALL_RGBA),
        ]

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        small_xy, big_xy = self.sample_positions(rng, [(0.0, 0.0), (0.0, 0.0)], min_distance=0.12)
        physics.set_free_pose("big_roll/joint", [*big_xy, SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi)))
        physics.set_free_pose("small_roll/joint", [*small_xy, SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi)))

    def evaluate(self, physics) -> dict[str, Any]:
        contacts = physics.contacts()
        small_geoms = self.body_geoms(physics, "small_roll")
        small, big = physics.body_pos("small_roll"), physics.body_pos("big_roll")
        axis_distance = float(np.linalg.norm(small[:2] - big[:2]))
        clearance = BIG_TAPE_ROLL.inner_radius - SMALL_TAPE_ROLL.outer_radius
        inside = bool(axis_distance < clearance + 0.003 and small[2] < big[2] + BIG_TAPE_ROLL.height)
        fingers = self.grippers_touching(contacts, small_geoms)
        released = self.released(contacts, small_geoms)
        at_rest = self.at_rest(physics, "small_roll")
        return {
            "success": inside and released and at_rest,
            "inside_opening": inside,
            "grasped": max(fingers.values()) == 2 and not self.on_table(contacts, small_geoms),
            "released": released,
            "at_rest": at_rest,
            "axis_distance": axis_distance,
        }

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        if info["success"]:
            return 4.0
        if info["grasped"]:
            return 2.0 + float(1.0 - np.tanh(10.0 * info["axis_distance"]))
        small = physics.body_pos("small_roll")
        d = min(np.linalg.norm(self.tcp(physics, s) - small) for s in ("left", "right"))
        return float(1.0 - np.tanh(10.0 * d))


@register_expert("aloha/tape_roll_insertion")
class TapeRollInsertionExpert(ScriptedExpert):
    """Pinches the small roll's wall with the arm on its side, lowers it into the big roll's opening."""

    def plan(self, sim) -> dict[str, ArmScript]:
        physics = sim.physics
        small, big = physics.body_pos("small_roll"), physics.body_pos("big_roll")
        side = "left" if small[0] < 0 else "right"  # the pinch needs the near arm; lowering reaches further
        script = ArmScript(*sim.tcp_pose(side))
        grasp_z = 0.022  # TCP height: the fingertips reach 3 mm above the table
        offset = ring_pinch(script, side, small, SMALL_TAPE_ROLL, grasp_z)
        lift = BIG_TAPE_ROLL.height + 0.06
        script.move(1.5, [big[0] + offset[0], big[1] + offset[1], lift])
        script.move(0.8, [big[0] + offset[0], big[1] + offset[1], grasp_z + 0.004])
        script.hold(0.5, gripper=0.6)
        script.move(0.8, [big[0] + offset[0], big[1] + offset[1], lift])
        return {side: script}
