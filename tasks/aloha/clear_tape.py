"""Clear tape: take the thin, clear tape roll out of the box partly covered by a plate and hold it.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/clear_tape", image_size=16, cameras=("cam_high",))
    >>> _ = env.set_seed(0); td = env.reset()
    >>> env.last_info["success"], env.last_info["lifted"]
    (False, False)
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geoalign_rl.tasks.aloha._suite import SPAWN_CLEARANCE, GeometryTask, quat_yaw, yaw_quat
from geoalign_rl.tasks.aloha.base import register_aloha_task
from geoalign_rl.tasks.aloha.experts import ArmScript, ScriptedExpert, register_expert, ring_pinch
from geoalign_rl.tasks.aloha.objects import CLEAR_TAPE, CLEAR_TAPE_RGBA, COVERED_BOX, covered_box_body, ring_body

__all__ = ["ClearTape", "ClearTapeExpert", "LIFT_ABOVE_BOX"]

LIFT_ABOVE_BOX = 0.02  # m: the tape's bottom must be this far above the box's walls to count as taken out


@register_aloha_task("clear_tape")
class ClearTape(GeometryTask):
    """Take the clear tape out of the box and hold it.

    **Task Description:** an open cardboard box (19 cm x 14 cm, 3.5 cm walls) has the far 45% of
    its opening covered by a plate lying on its walls. A thin (1.4 cm), clear (alpha 0.45, pale)
    tape roll lies on the box floor in the uncovered part, barely visible against the cardboard.
    The arm on the uncovered side pinches the tape's wall, lifts it out above the box and holds it.

    **Randomizations:** the box is placed uniformly in the 20 cm x 20 cm square centred at
    (0, 0.5), its uncovered side facing the left or the right arm (chosen uniformly), its yaw
    perturbed by up to +-0.3 rad; the tape is placed in the middle of the uncovered part, moved by
    up to 8 mm along the box and 15 mm across it, with a uniform yaw (it is round).

    **Success Conditions:** the tape is taken (its bottom is at least ``LIFT_ABOVE_BOX`` = 2 cm
    above the box's walls, off the box) and held stably (both fingers of one gripper touch it and
    it is at rest).

    Staged dense reward (max 4): reach ``1 - tanh(10 d)``; +1 pinched by both fingers of one
    gripper; +1 lifted (``min(1, height above the floor / lift height)``); +1 held at rest above the
    box (success).
    """

    instruction = "take the clear tape out of the box and hold it"
    axisymmetric = ("tape",)  # the oracle gives their position only
    max_episode_steps = 240  # the expert takes about 110 steps at 20 Hz
    max_dense_reward = 4.0

    def props(self) -> list[str]:
        return [covered_box_body("box"), ring_body("tape", CLEAR_TAPE, rgba=CLEAR_TAPE_RGBA)]

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        (box_xy,) = self.sample_positions(rng, [(0.0, 0.0)])
        box_yaw = rng.choice([0.0, np.pi]) + rng.uniform(-0.3, 0.3)
        physics.set_free_pose("box/joint", [*box_xy, SPAWN_CLEARANCE], yaw_quat(box_yaw))
        # the middle of the uncovered part, in the box's frame, then jittered
        local = np.array([0.5 * (-COVERED_BOX.half_x + COVERED_BOX.cover_edge), 0.0])
        local += rng.uniform([-0.008, -0.015], [0.008, 0.015])
        c, s = np.cos(box_yaw), np.sin(box_yaw)
        tape_xy = np.asarray(box_xy) + [c * local[0] - s * local[1], s * local[0] + c * local[1]]
        physics.set_free_pose(
            "tape/joint", [*tape_xy, COVERED_BOX.wall + 2 * SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi))
        )

    def evaluate(self, physics) -> dict[str, Any]:
        contacts = physics.contacts()
        tape_geoms = self.body_geoms(physics, "tape")
        tape, box = physics.body_pos("tape"), physics.body_pos("box")
        height = float(tape[2] - box[2])  # the tape's bottom above the box's bottom
        lifted = bool(height > COVERED_BOX.top + LIFT_ABOVE_BOX) and not self.touching(
            contacts, tape_geoms, self.body_geoms(physics, "box")
        )
        fingers = self.grippers_touching(contacts, tape_geoms)
        pinched = max(fingers.values()) == 2
        at_rest = self.at_rest(physics, "tape")
        return {
            "success": lifted and pinched and at_rest,
            "lifted": lifted,
            "pinched": pinched,
            "at_rest": at_rest,
            "height_above_floor": height - COVERED_BOX.wall,
        }

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        if info["success"]:
            return 4.0
        if info["pinched"]:
            lift = COVERED_BOX.height + LIFT_ABOVE_BOX
            return 2.0 + float(np.clip(info["height_above_floor"] / lift, 0.0, 1.0))
        d = min(np.linalg.norm(self.tcp(physics, s) - physics.body_pos("tape")) for s in ("left", "right"))
        return float(1.0 - np.tanh(10.0 * d))


@register_expert("aloha/clear_tape")
class ClearTapeExpert(ScriptedExpert):
    """Pinches the tape's wall with the arm facing the uncovered side, lifts it 12 cm above the box, holds."""

    def plan(self, sim) -> dict[str, ArmScript]:
        physics = sim.physics
        tape = physics.body_pos("tape")
        box_yaw = quat_yaw(physics.body_quat("box"))
        side = "left" if np.cos(box_yaw) > 0 else "right"  # the uncovered part faces -x of the box frame
        script = ArmScript(*sim.tcp_pose(side))
        grasp_z = tape[2] + 0.021  # TCP height: the fingertips reach 2 mm above the box floor
        offset = ring_pinch(script, side, tape, CLEAR_TAPE, grasp_z, above=0.09)
        script.move(1.0, [tape[0] + offset[0], tape[1] + offset[1], physics.body_pos("box")[2] + COVERED_BOX.top + 0.12])
        script.hold(1.0)
        return {side: script}
