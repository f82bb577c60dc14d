"""The ALOHA task base: ManiSkill-style hooks on the bimanual ALOHA model, and task registration.

A task is one file with one :class:`AlohaTask` subclass, decorated with :func:`register_aloha_task`:

* class attributes ``instruction`` and ``max_episode_steps`` (control steps at 20 Hz);
* :meth:`AlohaTask.build_scene` adds the task's objects to the ALOHA ``MjSpec`` (arms, table,
  lights and cameras are already there; ``spec.worldbody.add_body(...)``, ``add_geom``,
  ``add_freejoint``, or ``spec.attach`` of another MJCF);
* :meth:`AlohaTask.initialize_episode` randomizes the scene from ``rng`` (a seeded
  ``np.random.Generator``: the same seed gives the same scene);
* :meth:`AlohaTask.evaluate` returns ``{"success": bool, ...components}``;
* :meth:`AlohaTask.compute_dense_reward` is a staged dense reward and
  :meth:`AlohaTask.compute_normalized_dense_reward` divides it by ``max_dense_reward``.

Write the docstring with **Task Description / Randomizations / Success Conditions**, as ManiSkill does.
The env is :class:`geoalign_rl.envs.aloha.AlohaEnv`; ``physics`` is a
:class:`geoalign_rl.envs.mujoco.MujocoPhysics` (``physics.model``, ``physics.data``, ``contacts()``,
``set_free_pose()``, ...). The end-effector (mocap) variant of every task is one override away:
``make_env("aloha/<name>", control_mode="ee_mocap")`` (:func:`geoalign_rl.tasks.make_env`), for scripted experts.

Example:
    >>> from geoalign_rl.tasks.registry import get_task
    >>> spec = get_task("aloha/transfer_cube")
    >>> spec.cameras, spec.control_mode
    (('cam_high', 'cam_left_wrist', 'cam_right_wrist'), 'joint_pos')
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from geoalign_rl.envs.aloha import AlohaConfig, AlohaEnv
from geoalign_rl.tasks.registry import TaskSpec, register_task

__all__ = ["AlohaTask", "register_aloha_task", "make_aloha_task", "TABLE_GEOM", "GRIPPER_FINGER_GEOMS"]

TABLE_GEOM = "table"  # the table-top geom of gym-aloha's scene
# Finger geoms of each gripper, for contact checks.
GRIPPER_FINGER_GEOMS = {
    side: (f"vx300s_{side}/10_left_gripper_finger", f"vx300s_{side}/10_right_gripper_finger")
    for side in ("left", "right")
}


class AlohaTask:
    """Base class of ALOHA tasks (see the module docstring for the hooks)."""

    name: ClassVar[str] = ""  # set by register_aloha_task
    instruction: ClassVar[str] = ""
    max_episode_steps: ClassVar[int] = 400
    max_dense_reward: ClassVar[float] = 1.0
    # Bodies symmetric about their vertical axis (a plate, a ring, a bottle): the oracle observation
    # gives their position only, as their yaw is no information (a random number per episode).
    axisymmetric: ClassVar[tuple[str, ...]] = ()
    # Bodies that look the same after a turn of 2 pi / n about the vertical ({body: n}; a cube: 4):
    # their yaw can be read off an image modulo 2 pi / n only, so a readout predicts it through the
    # n-fold harmonic of the oracle observation (policy.symmetric_yaw.SymmetricYaw).
    yaw_symmetry: ClassVar[dict[str, int]] = {}

    def build_scene(self, spec) -> None:
        """Adds the task's objects to the ALOHA ``mujoco.MjSpec``."""

    def initialize_episode(self, physics, rng: np.random.Generator) -> None:
        """Places the objects for a new episode (the arms are already at their start pose)."""

    def evaluate(self, physics) -> dict[str, Any]:
        """``{"success": bool, ...}`` with the success condition's components."""
        raise NotImplementedError

    def compute_dense_reward(self, physics, info: dict[str, Any]) -> float:
        """A staged dense reward in ``[0, max_dense_reward]``."""
        return float(info["success"]) * self.max_dense_reward

    def compute_normalized_dense_reward(self, physics, info: dict[str, Any]) -> float:
        """:meth:`compute_dense_reward` scaled to ``[0, 1]``."""
        return self.compute_dense_reward(physics, info) / self.max_dense_reward

    # -- helpers for subclasses ------------------------------------------------------------------
    @staticmethod
    def gripper_touches(physics, side: str, geom: str, contacts: set | None = None) -> bool:
        """Whether a finger of ``side``'s gripper touches ``geom``."""
        contacts = physics.contacts() if contacts is None else contacts
        return any((geom, finger) in contacts for finger in GRIPPER_FINGER_GEOMS[side])


def make_aloha_task(spec: TaskSpec, **overrides: Any):
    """Factory of every ``aloha/`` task: an :class:`~geoalign_rl.envs.aloha.AlohaEnv` running it.

    ``overrides`` are :class:`~geoalign_rl.envs.aloha.AlohaConfig` fields plus ``preset``
    (``cpu``, ``paper`` or ``gym_aloha``) and ``device``.
    """
    preset = overrides.pop("preset", "cpu")
    device = overrides.pop("device", None)
    fields = {
        "cameras": spec.cameras,
        "control_mode": spec.control_mode,
        "max_episode_steps": spec.max_episode_steps,
        **overrides,
    }
    task = spec.env_kwargs["task"]()
    return AlohaEnv(task, AlohaConfig.from_preset(preset, **fields), device=device)


def register_aloha_task(name: str):
    """Class decorator: registers ``cls`` as task ``aloha/<name>`` with its instruction and budget."""

    def wrap(cls: type[AlohaTask]) -> type[AlohaTask]:
        if not issubclass(cls, AlohaTask):
            raise TypeError(f"{cls!r} is not an AlohaTask subclass")
        if not cls.instruction:
            raise ValueError(f"{cls.__name__}.instruction is empty: every task needs an instruction")
        cls.name = name
        register_task(
            TaskSpec(
                id=f"aloha/{name}",
                suite="aloha",
                instruction=cls.instruction,
                cameras=("cam_high", "cam_left_wrist", "cam_right_wrist"),
                max_episode_steps=cls.max_episode_steps,
                control_mode="joint_pos",
                factory=make_aloha_task,
                env_kwargs={"task": cls},
                description=(cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "",
            )
        )
        return cls

    return wrap
