"""Simulator adapters (ManiSkill, MuJoCo/ALOHA, LIBERO) as TorchRL environments, built from task ids.

This folder is installed as ``geoalign_rl.envs`` (see the package mapping in pyproject.toml); it
is never a top-level ``envs`` module.

* :func:`make_env` builds the TorchRL env of any registered task id
  (:mod:`geoalign_rl.tasks.registry`), e.g. ``make_env("maniskill/PickCube-v1",
  cameras=("base_camera", "hand_camera"), image_size=128)`` or ``make_env("aloha/transfer_cube")``.
* :func:`make_batched_env` runs several of them as a ``ParallelEnv`` (or ``SerialEnv``).

Every env serves one schema (:mod:`geoalign_rl.envs._schema`) and exposes ``camera_names``,
``image_size``, ``state_layout``, ``action_dim``, ``instruction``, ``max_episode_steps`` and
``task_id``;
:func:`check_env_compatible` compares them with what a policy expects.

Example:
    >>> env = make_env("aloha/transfer_cube", image_size=(48, 64), max_episode_steps=3)
    >>> env.camera_names, env.image_size, env.action_dim
    (('cam_high', 'cam_left_wrist', 'cam_right_wrist'), (48, 64), 14)
    >>> env.rollout(3)[keys.image_key("cam_high")].shape
    torch.Size([3, 3, 48, 64])
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

from geoalign_rl import keys
from geoalign_rl.envs._schema import check_env_compatible

if __name__ == "envs":  # imported as a top-level module, e.g. `import envs` from the repository root
    raise ImportError("'envs' is not a top-level module: import geoalign_rl.envs instead")

__all__ = [
    "make_env",
    "make_batched_env",
    "check_env_compatible",
    "ENV_ATTRIBUTES",
    "ManiSkillWrapper",
    "ManiSkillEnv",
    "ManiSkillConfig",
    "CameraPose",
    "MujocoEnv",
    "MujocoConfig",
    "AlohaEnv",
    "AlohaConfig",
    "LiberoEnv",
    "LiberoConfig",
]

# The attributes every env of this package exposes (batched envs copy them from a sub-env).
ENV_ATTRIBUTES = ("camera_names", "image_size", "state_layout", "action_dim", "instruction", "max_episode_steps")

_LAZY = {
    "ManiSkillWrapper": "geoalign_rl.envs.maniskill",
    "ManiSkillEnv": "geoalign_rl.envs.maniskill",
    "ManiSkillConfig": "geoalign_rl.envs.maniskill",
    "CameraPose": "geoalign_rl.envs.maniskill",
    "MujocoEnv": "geoalign_rl.envs.mujoco",
    "MujocoConfig": "geoalign_rl.envs.mujoco",
    "AlohaEnv": "geoalign_rl.envs.aloha",
    "AlohaConfig": "geoalign_rl.envs.aloha",
    "LiberoEnv": "geoalign_rl.envs.libero",
    "LiberoConfig": "geoalign_rl.envs.libero",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'geoalign_rl.envs' has no attribute {name!r}")


def make_env(task_id: str, **overrides: Any):
    """The TorchRL env of registered task ``task_id`` with ``overrides`` applied.

    Args:
        task_id: ``maniskill/<EnvId>``, ``aloha/<name>`` or ``libero_<suite>/<name>`` (see
            ``geoalign tasks list``; LIBERO needs the ``libero`` extra).
        **overrides: env settings: ``cameras``, ``image_size`` (int or ``(H, W)``), ``depth``,
            ``camera_params``, ``max_episode_steps``, ``control_mode``, ``preset`` (``cpu`` or
            ``paper``), and the simulator's own config fields
            (:class:`~geoalign_rl.envs.maniskill.ManiSkillConfig`,
            :class:`~geoalign_rl.envs.aloha.AlohaConfig`,
            :class:`~geoalign_rl.envs.libero.LiberoConfig`).
    """
    from geoalign_rl.tasks.registry import get_task

    env = get_task(task_id).make(**overrides)
    env.task_id = task_id
    return env


class _TaskEnvFactory:
    """Picklable ``() -> env`` for batched envs; remembers the env attributes of the first env it made."""

    def __init__(self, task_id: str, overrides: dict[str, Any]):
        self.task_id = task_id
        self.overrides = overrides
        self.info: dict[str, Any] | None = None

    def __call__(self):
        env = make_env(self.task_id, **self.overrides)
        if self.info is None:
            self.info = {name: getattr(env, name) for name in ENV_ATTRIBUTES}
        return env

    def __getstate__(self):
        return {"task_id": self.task_id, "overrides": self.overrides, "info": None}


def make_batched_env(
    task_id: str,
    num_envs: int,
    *,
    parallel: bool = True,
    mp_start_method: str = "spawn",
    **overrides: Any,
):
    """``num_envs`` envs of ``task_id`` as one batched env (batch size ``[num_envs]``).

    Args:
        task_id, overrides: as in :func:`make_env`.
        num_envs: number of sub-envs.
        parallel: one process per sub-env (``ParallelEnv``); ``False`` steps them in this
            process (``SerialEnv``), the only choice where subprocesses are not allowed.
        mp_start_method: ``spawn`` or ``forkserver`` (``fork`` hangs with SAPIEN rendering).

    Each sub-env resets on its own (``_reset`` masks); the env attributes are copied from the
    first sub-env.
    """
    from torchrl.envs import ParallelEnv, SerialEnv

    if num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r} is invalid: expected a positive integer")
    if mp_start_method not in ("spawn", "forkserver"):
        raise ValueError(f"mp_start_method={mp_start_method!r} is invalid: expected 'spawn' or 'forkserver'")
    factory = _TaskEnvFactory(task_id, dict(overrides))
    if parallel:
        env = ParallelEnv(num_envs, factory, mp_start_method=mp_start_method)
    else:
        env = SerialEnv(num_envs, factory)
        env.start()
    if factory.info is None:  # no sub-env was built in this process yet
        factory().close()
    for name, value in factory.info.items():
        setattr(env, name, value)
    env.task_id = task_id
    return env
