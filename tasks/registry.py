"""The task registry: one :class:`TaskSpec` per task id, read by :func:`geoalign_rl.tasks.make_env`.

Task ids are ``<suite>/<name>``: ``maniskill/<EnvId>`` (``tasks/maniskill/``), ``aloha/<name>``
(``tasks/aloha/``) and ``libero_spatial/<name>``, ``libero_object/...``, ... (``tasks/libero/``).
Suites register their tasks when imported; :func:`get_task` and :func:`list_tasks` import the
built-in suites first, so a lookup never misses a task because its module was not imported yet.

Example:
    >>> spec = get_task("maniskill/PickCube-v1")
    >>> spec.suite, spec.cameras, spec.max_episode_steps
    ('maniskill', ('base_camera', 'hand_camera'), 100)
    >>> get_task("maniskill/PickCub-v1")
    Traceback (most recent call last):
    ...
    KeyError: "no task 'maniskill/PickCub-v1'; close matches: ['maniskill/PickCube-v1', ...]"
    >>> "aloha/transfer_cube" in [t.id for t in list_tasks("aloha")]
    True
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["TaskSpec", "register_task", "get_task", "list_tasks", "suite_tasks", "SUITES", "BENCHMARK_SUITES"]

# Built-in suites: suite name -> module that registers its tasks on import (one suite per LIBERO suite).
SUITES = {
    "maniskill": "geoalign_rl.tasks.maniskill",
    "aloha": "geoalign_rl.tasks.aloha",
    **{s: "geoalign_rl.tasks.libero" for s in ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")},
}


@dataclass(frozen=True)
class TaskSpec:
    """What a task is: its id, instruction, cameras, budget, control mode, and how to build it.

    ``factory(spec, **overrides)`` returns the TorchRL env; ``overrides`` are the keyword arguments
    given to :func:`~geoalign_rl.tasks.make_env` (``cameras``, ``image_size``, ``control_mode``,
    ``max_episode_steps``, ``depth``, ...). It must be a module-level function so that
    ``functools.partial(make_env, task_id)`` pickles for ``ParallelEnv``.
    """

    id: str  # "<suite>/<name>"
    suite: str  # a key of SUITES: "maniskill", "aloha", "libero_spatial", ...
    instruction: str  # the language instruction served with every step
    cameras: tuple[str, ...]  # default cameras, in the order they are served
    max_episode_steps: int  # episode budget (truncated afterwards)
    control_mode: str  # default control mode (the action space)
    factory: Callable[..., Any]  # factory(spec, **overrides) -> torchrl EnvBase
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # fixed extra kwargs for the factory
    description: str = ""  # one line for `geoalign tasks list`

    def __post_init__(self):
        if self.id.count("/") != 1 or not self.id.startswith(self.suite + "/"):
            raise ValueError(f"TaskSpec.id={self.id!r} is invalid: expected '{self.suite}/<name>'")
        if self.max_episode_steps <= 0:
            raise ValueError(f"TaskSpec.max_episode_steps={self.max_episode_steps!r} is invalid: expected > 0")

    @property
    def name(self) -> str:
        """The id without its suite prefix (``PickCube-v1``, ``transfer_cube``)."""
        return self.id.split("/", 1)[1]

    def make(self, **overrides: Any):
        """Builds the env (same as ``make_env(self.id, **overrides)``)."""
        return self.factory(self, **overrides)


_REGISTRY: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec, *, replace: bool = False) -> TaskSpec:
    """Adds ``spec`` to the registry; registering an existing id again is an error unless ``replace``."""
    if spec.id in _REGISTRY and not replace and _REGISTRY[spec.id] != spec:
        raise ValueError(f"task {spec.id!r} is already registered (pass replace=True to override it)")
    _REGISTRY[spec.id] = spec
    return spec


def _load_suites() -> None:
    for module in SUITES.values():
        importlib.import_module(module)


def get_task(task_id: str) -> TaskSpec:
    """The :class:`TaskSpec` of ``task_id``; a ``KeyError`` listing close matches otherwise."""
    _load_suites()
    if task_id not in _REGISTRY:
        close = difflib.get_close_matches(task_id, list(_REGISTRY), n=5, cutoff=0.5)
        hint = f"close matches: {close}" if close else f"registered: {sorted(_REGISTRY)}"
        raise KeyError(f"no task {task_id!r}; {hint}")
    return _REGISTRY[task_id]


def list_tasks(suite: str | None = None) -> list[TaskSpec]:
    """Registered tasks, sorted by id; only ``suite``'s when given."""
    _load_suites()
    if suite is not None and suite not in {s.suite for s in _REGISTRY.values()} | set(SUITES):
        raise KeyError(f"no suite {suite!r}: expected one of {sorted(SUITES)}")
    return [s for _, s in sorted(_REGISTRY.items()) if suite is None or s.suite == suite]


# Named evaluation suites (task ids in the paper's table order) on top of the registry's suites.
BENCHMARK_SUITES: dict[str, tuple[str, ...]] = {
    # The paper's eight real-world ALOHA tasks (Table "Real-world ALOHA deployment"), in simulation.
    "aloha_geometry": (
        "aloha/clear_tape",
        "aloha/transparent_bottle",
        "aloha/tape_roll_insertion",
        "aloha/plate_front",
        "aloha/plate_behind",
        "aloha/plate_left",
        "aloha/plate_right",
        "aloha/plate_top",
    ),
}


def suite_tasks(name: str) -> list[str]:
    """Task ids of suite ``name``: a benchmark suite (``aloha_geometry``, ``libero_all``) or a registry suite.

    >>> suite_tasks("aloha_geometry")[:2]
    ['aloha/clear_tape', 'aloha/transparent_bottle']
    """
    _load_suites()  # suite modules may add benchmark suites (tasks/libero adds libero_all, ...)
    if name in BENCHMARK_SUITES:
        for task_id in BENCHMARK_SUITES[name]:
            get_task(task_id)  # fail early on a missing task
        return list(BENCHMARK_SUITES[name])
    try:
        return [s.id for s in list_tasks(name)]
    except KeyError:
        raise KeyError(f"no suite {name!r}: expected one of {sorted({*BENCHMARK_SUITES, *SUITES})}") from None
