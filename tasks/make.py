"""Env factories by task id: :func:`make_env` and :func:`make_batched_env`.

They sit at the level that knows both sides: the task registry (:mod:`geoalign_rl.tasks.registry`)
and the simulator adapters below it (:mod:`geoalign_rl.envs`, which imports nothing of
``geoalign_rl.tasks``). Import them as ``from geoalign_rl.tasks import make_env`` (or
``from geoalign_rl import make_env``).

Example:
    >>> from geoalign_rl import keys
    >>> env = make_env("aloha/transfer_cube", image_size=(48, 64), max_episode_steps=3)
    >>> env.task_id, env.camera_names, env.image_size, env.action_dim
    ('aloha/transfer_cube', ('cam_high', 'cam_left_wrist', 'cam_right_wrist'), (48, 64), 14)
    >>> env.rollout(3)[keys.image_key("cam_high")].shape
    torch.Size([3, 3, 48, 64])
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

from geoalign_rl.envs import ENV_ATTRIBUTES
from geoalign_rl.tasks.registry import get_task

__all__ = ["make_env", "make_batched_env", "frame_options", "RENDER_EVERY_SUITES"]

# Suites whose envs are MujocoEnv subclasses, which can render every k-th step only
# (MujocoConfig.render_every); LIBERO's robosuite and ManiSkill render inside their own step.
RENDER_EVERY_SUITES = ("aloha",)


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

    The env exposes the attributes of :data:`geoalign_rl.envs.ENV_ATTRIBUTES` and ``task_id``.
    """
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
    num_threads: int | None = None,
    shared_buffers: bool = True,
    **overrides: Any,
):
    """``num_envs`` envs of ``task_id`` as one batched env (batch size ``[num_envs]``).

    Args:
        task_id, overrides: as in :func:`make_env`.
        num_envs: number of sub-envs.
        parallel: one process per sub-env (``ParallelEnv``); ``False`` steps them in this
            process (``SerialEnv``), the only choice where subprocesses are not allowed.
        mp_start_method: ``spawn`` or ``forkserver`` (``fork`` hangs with SAPIEN rendering).
        num_threads: torch threads of this process once the workers run (``ParallelEnv`` only;
            ``None``: TorchRL's default, the cores left after one per worker).
        shared_buffers: ``ParallelEnv`` only. ``True`` (TorchRL's default): the workers write into
            shared memory and this process spin-polls a flag per worker until they are done, which
            takes a core from them where there are no more cores than workers; ``False``: the
            results come back through the pipes and this process sleeps until they arrive.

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
        env = ParallelEnv(num_envs, factory, mp_start_method=mp_start_method, num_threads=num_threads,
                          use_buffers=None if shared_buffers else False)
    else:
        env = SerialEnv(num_envs, factory)
        env.start()
    if factory.info is None:  # no sub-env was built in this process yet
        factory().close()
    for name, value in factory.info.items():
        setattr(env, name, value)
    env.task_id = task_id
    return env


def frame_options(task_id: str, render_every: int) -> dict[str, Any]:
    """The :func:`make_env` options that render ``task_id``'s cameras only every ``render_every`` steps.

    ``{}`` where its env renders every step anyway (``render_every=1``) or cannot skip frames (a suite
    outside :data:`RENDER_EVERY_SUITES`).

    Example:
        >>> frame_options("aloha/transfer_cube", 8), frame_options("maniskill/PickCube-v1", 8)
        ({'render_every': 8}, {})
    """
    if render_every == 1 or get_task(task_id).suite not in RENDER_EVERY_SUITES:
        return {}
    return {"render_every": int(render_every)}
