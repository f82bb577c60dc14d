"""Plate relations: place the red block in front of, behind, left of, right of, or on top of the plate.

The five tasks share this module: one :class:`PlateRelation` class with a ``relation`` parameter,
registered five times (``aloha/plate_front``, ``plate_behind``, ``plate_left``, ``plate_right``,
``plate_top``), because they differ only in the target region.

Relations are read in the frame of a person facing the robots from the open side of the table
(the ``angle`` camera's view, looking along +y): **front** is towards them (-y), **behind** away
(+y), **left** is -x and **right** is +x.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/plate_top", image_size=16, cameras=("cam_high",))
    >>> _ = env.set_seed(0); td = env.reset()
    >>> env.last_info["success"], env.last_info["in_region"]
    (False, False)
    >>> env.close()
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from geoalign_rl.tasks.aloha._suite import SPAWN_CLEARANCE, GeometryTask, quat_yaw, yaw_quat
from geoalign_rl.tasks.aloha.base import register_aloha_task
from geoalign_rl.tasks.aloha.experts import ArmScript, ScriptedExpert, face_yaw, pick, place, register_expert
from geoalign_rl.tasks.aloha.objects import BLOCK_HALF, PLATE, cube_body, plate_body

__all__ = ["PlateRelation", "PlateRelationExpert", "RELATIONS", "NEAR_BAND"]

# relation -> unit direction (x, y) from the plate centre, or None for "on top"
RELATIONS: dict[str, tuple[float, float] | None] = {
    "front": (0.0, -1.0),
    "behind": (0.0, 1.0),
    "left": (-1.0, 0.0),
    "right": (1.0, 0.0),
    "top": None,
}
NEAR_BAND = 0.12  # m beyond the rim: how far "in front of the plate" (etc.) reaches
CARRY_SPEED = 0.15  # m/s: faster carries shake the block out of the grasp in the joint-space replay
PLACE_GAP = 0.06  # m from the rim to the block centre where the expert puts it (a turned block clears the rim)


class PlateRelation(GeometryTask):
    """Place the red block in the instructed region relative to the plate.

    **Task Description:** a plate (17 cm across, low blue rim) and a 4 cm red block lie on the
    table. One arm picks the block and sets it down in the region the instruction names: in front
    of, behind, left of or right of the plate (next to its rim) or on top of it, then lets go.

    **Randomizations:** the plate and the block are each placed uniformly in the 20 cm x 20 cm
    square centred at (0, 0.5), at least 14 cm apart, and redrawn while the block already lies in
    the target region; plate and block yaws uniform in [-pi, pi) (the plate is round; the
    relations are in the table's frame, not the plate's).

    **Success Conditions:** the block's centre is in the instructed region, no finger touches the
    block, and it is at rest (stable after release). Side regions: the block's centre is between
    the rim and ``NEAR_BAND`` = 12 cm beyond it along the relation's direction, within the plate's
    radius sideways, and the block stands on the table (not on the plate). Top: the centre is within
    the plate's inner radius of its axis and the block rests on the plate.

    Staged dense reward (max 4): reach ``1 - tanh(10 d)``; +1 grasped; +1 carried towards the
    target (``1 - tanh(10 d_target)``); +1 released in the region at rest (success).
    """

    relation: ClassVar[str] = ""
    axisymmetric = ("plate",)  # the oracle gives their position only
    yaw_symmetry = {"block": 4}  # a cube
    max_episode_steps = 300  # the expert takes about 150 steps at 20 Hz
    max_dense_reward = 4.0

    def props(self) -> list[str]:
        return [plate_body("plate"), cube_body("block", BLOCK_HALF, rgba=(0.85, 0.1, 0.1, 1), mass=0.05)]

    def target(self, plate_xyz: np.ndarray) -> np.ndarray:
        """Where the block's centre goes (the expert's target, also the reward's)."""
        direction = RELATIONS[self.relation]
        if direction is None:
            return plate_xyz + [0, 0, PLATE.thickness + BLOCK_HALF]
        return plate_xyz + (PLATE.radius + PLACE_GAP) * np.array([*direction, 0.0]) + [0, 0, BLOCK_HALF]

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        for _ in range(100):
            block_xy, plate_xy = self.sample_positions(rng, [(0.0, 0.0), (0.0, 0.0)], min_distance=0.14)
            if not self._in_region(np.array([*block_xy, BLOCK_HALF]), np.array([*plate_xy, 0.0]), on_plate=False):
                break
        physics.set_free_pose("plate/joint", [*plate_xy, SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi)))
        physics.set_free_pose(
            "block/joint", [*block_xy, BLOCK_HALF + SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi))
        )

    def _in_region(self, block: np.ndarray, plate: np.ndarray, on_plate: bool) -> bool:
        offset = block[:2] - plate[:2]
        direction = RELATIONS[self.relation]
        if direction is None:
            return bool(np.linalg.norm(offset) < PLATE.radius - PLATE.rim_width and on_plate)
        u = np.asarray(direction)
        along, lateral = float(offset @ u), float(offset @ np.array([-u[1], u[0]]))
        return bool(PLATE.radius < along < PLATE.radius + NEAR_BAND and abs(lateral) < PLATE.radius and not on_plate)

    def evaluate(self, physics) -> dict[str, Any]:
        contacts = physics.contacts()
        block_geoms = self.body_geoms(physics, "block")
        block, plate = physics.body_pos("block"), physics.body_pos("plate")
        on_plate = bool(
            self.touching(contacts, block_geoms, self.body_geoms(physics, "plate")) and block[2] > plate[2] + PLATE.thickness
        )
        in_region = self._in_region(block, plate, on_plate)
        fingers = self.grippers_touching(contacts, block_geoms)
        released = self.released(contacts, block_geoms)
        at_rest = self.at_rest(physics, "block")
        return {
            "success": in_region and released and at_rest,
            "in_region": in_region,
            "on_plate": on_plate,
            "grasped": max(fingers.values()) == 2 and not self.on_table(contacts, block_geoms),
            "released": released,
            "at_rest": at_rest,
            "target_distance": float(np.linalg.norm(block - self.target(plate))),
        }

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        if info["success"]:
            return 4.0
        if info["grasped"]:
            return 2.0 + float(1.0 - np.tanh(10.0 * info["target_distance"]))
        d = min(np.linalg.norm(self.tcp(physics, s) - physics.body_pos("block")) for s in ("left", "right"))
        return float(1.0 - np.tanh(10.0 * d))


class PlateRelationExpert(ScriptedExpert):
    """Picks the block top-down with the arm nearer to the pick-and-place path and sets it at the target."""

    def plan(self, sim) -> dict[str, ArmScript]:
        physics, task = sim.physics, sim.env.task
        block = physics.body_pos("block")
        target = task.target(physics.body_pos("plate"))
        side = "left" if block[0] + target[0] < 0 else "right"
        yaw = face_yaw(0.0 if side == "left" else np.pi, quat_yaw(physics.body_quat("block")))
        tcp_below_top = 0.012  # the fingertips hold the block this far below its top face
        script = ArmScript(*sim.tcp_pose(side))
        pick(script, [block[0], block[1], 2 * BLOCK_HALF - tcp_below_top], yaw, above=0.1)
        carry = max(1.5, np.linalg.norm(target[:2] - block[:2]) / CARRY_SPEED)
        place(script, target + [0, 0, BLOCK_HALF - tcp_below_top + 0.004], above=0.08, retreat=0.1, t_move=carry)
        return {side: script}


_INSTRUCTIONS = {
    "front": "place the red block in front of the plate",
    "behind": "place the red block behind the plate",
    "left": "place the red block to the left of the plate",
    "right": "place the red block to the right of the plate",
    "top": "place the red block on top of the plate",
}

for _relation, _instruction in _INSTRUCTIONS.items():
    _task = type(
        f"Plate{_relation.capitalize()}",
        (PlateRelation,),
        {
            "relation": _relation,
            "instruction": _instruction,
            "__doc__": _instruction.capitalize() + "." + PlateRelation.__doc__.split(".", 1)[1],
            "__module__": __name__,
        },
    )
    register_aloha_task(f"plate_{_relation}")(_task)
    globals()[_task.__name__] = _task
    register_expert(f"aloha/plate_{_relation}")(
        type(f"Plate{_relation.capitalize()}Expert", (PlateRelationExpert,), {"__module__": __name__})
    )
