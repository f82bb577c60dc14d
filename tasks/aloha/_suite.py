"""What the eight ALOHA geometry tasks share, on top of :class:`~geoalign_rl.tasks.aloha.base.AlohaTask`.

:class:`GeometryTask` adds what the base class leaves to each task:

* :meth:`GeometryTask.props` returns the task's bodies as MJCF strings (:mod:`.objects`);
  ``build_scene`` attaches them to the ALOHA ``MjSpec`` and turns on MuJoCo's multi-point convex
  collisions (``multiccd``): without it a plate or box floor, whose only contact with the table mesh
  is one point, sinks into the table.
* pose sampling in the task's region (:meth:`GeometryTask.sample_positions`: uniform in a square of
  side ``REGION`` = 20 cm around the nominal pose, with a minimum distance between objects);
* the checks the success conditions are made of: which gripper touches a body, whether a body is
  released (no finger touches it) and at rest (:meth:`GeometryTask.at_rest`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from geoalign_rl.envs.aloha import tcp_position
from geoalign_rl.tasks.aloha.base import GRIPPER_FINGER_GEOMS, TABLE_GEOM, AlohaTask
from geoalign_rl.tasks.aloha.objects import geom_names

__all__ = ["GeometryTask", "REGION", "REST_LINEAR_SPEED", "REST_ANGULAR_SPEED", "SPAWN_CLEARANCE", "yaw_quat", "quat_yaw"]

REGION = 0.20  # side (m) of the square each pose is sampled in (the paper: ~20 cm x 20 cm)
REST_LINEAR_SPEED = 0.03  # m/s: below this a released object counts as at rest
REST_ANGULAR_SPEED = 0.5  # rad/s
SPAWN_CLEARANCE = 0.002  # m: props start this far above the table (touching it at reset makes stiff contacts explode)
FINGERS = frozenset(g for pair in GRIPPER_FINGER_GEOMS.values() for g in pair)


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` rad about the world z axis."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_yaw(quat: Sequence[float]) -> float:
    """Yaw (rad) of quaternion ``quat`` (w, x, y, z)."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class GeometryTask(AlohaTask):
    """Base of the geometry suite: props from MJCF strings, region sampling and contact checks."""

    # Nominal (x, y) of the centre of the task's sampling region, on the table (z = 0 is its top).
    NOMINAL: ClassVar[tuple[float, float]] = (0.0, 0.5)

    def props(self) -> list[str]:
        """The task's bodies as MJCF ``<body>`` strings (see :mod:`.objects`)."""
        raise NotImplementedError

    def build_scene(self, spec) -> None:
        import mujoco

        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_MULTICCD
        for xml in self.props():
            child = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{xml}</worldbody></mujoco>")
            spec.worldbody.add_frame().attach_body(child.worldbody.first_body(), "", "")

    # -- randomization -----------------------------------------------------------------------------
    def sample_positions(
        self,
        rng: np.random.Generator,
        offsets: Sequence[tuple[float, float]],
        *,
        jitter: float = REGION / 2,
        min_distance: float = 0.0,
        tries: int = 100,
    ) -> list[np.ndarray]:
        """One (x, y) per entry of ``offsets`` (nominal offsets from :attr:`NOMINAL`), each moved by
        up to ``jitter`` in x and y, redrawn until all pairs are at least ``min_distance`` apart."""
        nominal = np.asarray(self.NOMINAL, dtype=float)
        for _ in range(tries):
            xy = [nominal + np.asarray(o) + rng.uniform(-jitter, jitter, size=2) for o in offsets]
            if all(
                np.linalg.norm(a - b) >= min_distance for i, a in enumerate(xy) for b in xy[i + 1 :]
            ):
                return xy
        raise RuntimeError(f"no placement with min_distance={min_distance} after {tries} tries: the region is too small")

    # -- checks -----------------------------------------------------------------------------------
    @staticmethod
    def body_geoms(physics, body: str) -> frozenset[str]:
        """Names of ``body``'s geoms (and its sub-bodies')."""
        return frozenset(geom_names(physics.model, body))

    @staticmethod
    def touching(contacts: set, geoms_a: frozenset[str], geoms_b: frozenset[str]) -> bool:
        """Whether any geom of ``geoms_a`` touches any geom of ``geoms_b``."""
        return any(a in geoms_a and b in geoms_b for a, b in contacts)

    def grippers_touching(self, contacts: set, geoms: frozenset[str]) -> dict[str, int]:
        """Per side, how many of its two fingers touch one of ``geoms``."""
        return {
            side: sum(any((g, finger) in contacts for g in geoms) for finger in fingers)
            for side, fingers in GRIPPER_FINGER_GEOMS.items()
        }

    def released(self, contacts: set, geoms: frozenset[str]) -> bool:
        """No finger of either gripper touches ``geoms``."""
        return not self.touching(contacts, geoms, FINGERS)

    def on_table(self, contacts: set, geoms: frozenset[str]) -> bool:
        """Some geom of ``geoms`` touches the table."""
        return self.touching(contacts, geoms, frozenset((TABLE_GEOM,)))

    @staticmethod
    def at_rest(physics, body: str) -> bool:
        """``body``'s linear and angular speeds are below the rest thresholds."""
        velocity = physics.data.body(body).cvel  # (angular 3, linear 3) at the body's centre of mass frame
        return bool(
            np.linalg.norm(velocity[3:]) < REST_LINEAR_SPEED and np.linalg.norm(velocity[:3]) < REST_ANGULAR_SPEED
        )

    @staticmethod
    def local_xyz(physics, point: np.ndarray, body: str) -> np.ndarray:
        """``point`` (world) in ``body``'s frame."""
        b = physics.data.body(body)
        return b.xmat.reshape(3, 3).T @ (np.asarray(point) - b.xpos)

    @staticmethod
    def tcp(physics, side: str) -> np.ndarray:
        """World position between ``side``'s fingertips (13.5 cm out along the gripper link's x axis)."""
        return tcp_position(physics, side)
