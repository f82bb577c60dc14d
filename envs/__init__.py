"""Simulator adapters (ManiSkill, MuJoCo/ALOHA, LIBERO) as TorchRL environments.

This folder is installed as ``geoalign_rl.envs`` (see the package mapping in pyproject.toml); it
is never a top-level ``envs`` module. It sits below :mod:`geoalign_rl.tasks` and imports nothing
of it: envs by task id come from :func:`geoalign_rl.tasks.make_env` and
:func:`geoalign_rl.tasks.make_batched_env` (also ``from geoalign_rl import make_env``), which read
the task registry and build these adapters.

Every env serves one schema (:mod:`geoalign_rl.envs.schema`: specs, observation and step
TensorDicts) and exposes the attributes :data:`ENV_ATTRIBUTES` (plus ``task_id`` when built by
task id); :func:`check_env_compatible` compares them with what a policy expects.

Example:
    >>> from geoalign_rl.envs import AlohaConfig, AlohaEnv
    >>> from geoalign_rl.tasks.aloha.transfer_cube import TransferCube  # a task: tasks sit above the envs
    >>> env = AlohaEnv(TransferCube(), AlohaConfig(image_size=(48, 64), max_episode_steps=3))
    >>> env.camera_names, env.image_size, env.action_dim
    (('cam_high', 'cam_left_wrist', 'cam_right_wrist'), (48, 64), 14)
    >>> env.rollout(3)[keys.image_key("cam_high")].shape
    torch.Size([3, 3, 48, 64])
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

from geoalign_rl import keys
from geoalign_rl.envs.schema import check_env_compatible

if __name__ == "envs":  # imported as a top-level module, e.g. `import envs` from the repository root
    raise ImportError("'envs' is not a top-level module: import geoalign_rl.envs instead")

__all__ = [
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
# action_layout: one name per action dim; a dim that is an absolute target of a state entry carries that entry's
# name (ALOHA's joint targets, ManiSkill's pd_joint_pos arm), so a policy can predict it relative to the state.
# camera_zoom: {camera: factor} of the served cameras rendered zoomed in (MujocoConfig.camera_zoom; {} elsewhere).
ENV_ATTRIBUTES = ("camera_names", "image_size", "camera_zoom", "state_layout", "action_dim", "action_layout",
                  "instruction", "max_episode_steps")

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


# Names that moved up to geoalign_rl.tasks (envs sit below the task registry and never import it).
_MOVED_TO_TASKS = ("make_env", "make_batched_env")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _MOVED_TO_TASKS:
        raise ImportError(
            f"{name} builds envs from the task registry, so it lives in geoalign_rl.tasks, above the envs: "
            f"from geoalign_rl.tasks import {name}",
            name=name,
        )
    raise AttributeError(f"module 'geoalign_rl.envs' has no attribute {name!r}")

