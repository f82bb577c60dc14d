"""Transparent bottle: put the ice cube into the glass bottle through its mouth.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/transparent_bottle", image_size=16, cameras=("cam_high",))
    >>> _ = env.set_seed(0); td = env.reset()
    >>> env.last_info["success"], env.last_info["cube_inside"]
    (False, False)
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geoalign_rl.tasks.aloha._suite import SPAWN_CLEARANCE, GeometryTask, quat_yaw, yaw_quat
from geoalign_rl.tasks.aloha.base import register_aloha_task
from geoalign_rl.tasks.aloha.experts import ARM_BASES, ArmScript, ScriptedExpert, face_yaw, pick, place, register_expert
from geoalign_rl.tasks.aloha.objects import BOTTLE, ICE_CUBE_HALF, ICE_RGBA, bottle_body, cube_body

__all__ = ["TransparentBottle", "TransparentBottleExpert"]


@register_aloha_task("transparent_bottle")
class TransparentBottle(GeometryTask):
    """Put the ice cube into the transparent bottle.

    **Task Description:** a 2.2 cm translucent "ice cube" and an open glass bottle (13 cm tall,
    mouth 7.2 cm across, walls rendered at alpha 0.25) stand on the table. The arm on the cube's
    side picks the cube up, carries it over the mouth and drops it in. Seeing the bottle's mouth and
    inside through glass is the point of the task (the paper's transparent-container task).

    **Randomizations:** the cube and the bottle are each placed uniformly in the 20 cm x 20 cm square
    centred at (0, 0.5) on the table, at least 11 cm apart (centres); both yaws uniform in
    [-pi, pi) (the bottle is round, the cube is grasped along its faces).

    **Success Conditions:** the cube's centre is inside the bottle (radially within the inner radius
    minus half the cube, above the base, below the mouth), no finger touches the cube, and the cube
    is at rest (it entered through the mouth and stays inside).

    Staged dense reward (max 5): reach the cube ``1 - tanh(10 d)``; +1 grasped (both fingers of one
    gripper on it, off the table); +1 carried above the mouth (``1 - tanh(10 d_xy)`` of the
    horizontal distance to the bottle axis when higher than the mouth); +1 inside; +1 released
    inside at rest (success).
    """

    instruction = "put the ice cube into the transparent bottle"
    axisymmetric = ("bottle",)  # the oracle gives their position only
    yaw_symmetry = {"ice_cube": 4}  # a cube
    max_episode_steps = 300  # the expert takes about 140 steps at 20 Hz
    max_dense_reward = 5.0

    def props(self) -> list[str]:
        return [bottle_body("bottle"), cube_body("ice_cube", ICE_CUBE_HALF, rgba=ICE_RGBA, mass=0.015)]

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        cube_xy, bottle_xy = self.sample_positions(rng, [(0.0, 0.0), (0.0, 0.0)], min_distance=0.11)
        physics.set_free_pose("bottle/joint", [*bottle_xy, SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi)))
        physics.set_free_pose("ice_cube/joint", [*cube_xy, ICE_CUBE_HALF + SPAWN_CLEARANCE], yaw_quat(rng.uniform(-np.pi, np.pi)))

    def evaluate(self, physics) -> dict[str, Any]:
        contacts = physics.contacts()
        cube = self.body_geoms(physics, "ice_cube")
        local = self.local_xyz(physics, physics.body_pos("ice_cube"), "bottle")
        inside = bool(
            np.hypot(local[0], local[1]) < BOTTLE.inner_radius - ICE_CUBE_HALF * 0.5
            and BOTTLE.base < local[2] < BOTTLE.height
        )
        fingers = self.grippers_touching(contacts, cube)
        grasped = max(fingers.values()) == 2 and not self.on_table(contacts, cube)
        released = self.released(contacts, cube)
        at_rest = self.at_rest(physics, "ice_cube")
        return {
            "success": inside and released and at_rest,
            "cube_inside": inside,
            "grasped": grasped,
            "released": released,
            "at_rest": at_rest,
            "cube_height_in_bottle": float(local[2]),
            "cube_axis_distance": float(np.hypot(local[0], local[1])),
        }

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        if info["success"]:
            return 5.0
        if info["cube_inside"]:
            return 4.0
        if info["grasped"]:
            above = info["cube_height_in_bottle"] > BOTTLE.height
            return 2.0 + (1.0 - np.tanh(10.0 * info["cube_axis_distance"])) * above
        d = min(np.linalg.norm(self.tcp(physics, s) - physics.body_pos("ice_cube")) for s in ("left", "right"))
        return float(1.0 - np.tanh(10.0 * d))


def in_the_way(obstacle: np.ndarray, base: np.ndarray, target: np.ndarray, clearance: float = 0.11) -> bool:
    """Whether ``obstacle`` (x, y) stands within ``clearance`` of the table path from ``base`` to ``target``,
    between them: there the gripper bar, which trails the fingers towards the arm, hits a 13 cm bottle."""
    path = np.asarray(target[:2]) - base
    s = float(np.clip((np.asarray(obstacle[:2]) - base) @ path / (path @ path), 0.0, 1.0))
    return bool(s < 1.0 and np.linalg.norm(base + s * path - obstacle[:2]) < clearance)


@register_expert("aloha/transparent_bottle")
class TransparentBottleExpert(ScriptedExpert):
    """Picks the cube top-down with the arm on its side (the other arm when the bottle is in the way),
    lifts it above the mouth, drops it in."""

    def plan(self, sim) -> dict[str, ArmScript]:
        physics = sim.physics
        cube = physics.body_pos("ice_cube")
        bottle = physics.body_pos("bottle")
        side = "left" if cube[0] < 0 else "right"
        if in_the_way(bottle, ARM_BASES[side], cube):  # the gripper would hit the bottle going down
            side = "right" if side == "left" else "left"
        heading = 0.0 if side == "left" else np.pi
        yaw = face_yaw(heading, quat_yaw(physics.body_quat("ice_cube")))
        script = ArmScript(*sim.tcp_pose(side))
        pick(script, [cube[0], cube[1], ICE_CUBE_HALF + 0.012], yaw, above=0.1)
        script.move(0.6, [cube[0], cube[1], BOTTLE.height + 0.06])
        place(script, [bottle[0], bottle[1], BOTTLE.height + 0.04], above=0.03, retreat=0.05)
        return {side: script}
