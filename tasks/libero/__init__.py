"""The LIBERO suites as registry tasks: ``libero_spatial/<task>``, ``libero_object/<task>``, ...

One registry suite per LIBERO suite (``libero_spatial``, ``libero_object``, ``libero_goal``,
``libero_10`` = LIBERO-Long, ``libero_90``); task ids are ``<suite>/<LIBERO task name>``, the names
of LIBERO's BDDL and demonstration files (``<name>_demo.hdf5``). Registering needs no LIBERO
import (the names are in :mod:`.task_names`); building an env needs the ``libero`` extra.

Benchmark suites (``geoalign eval --suite NAME``, tasks in LIBERO's order): ``libero_spatial``,
``libero_object``, ``libero_goal``, ``libero_10`` (10 tasks each) and ``libero_all``, the 40 tasks
of the paper's LIBERO protocol (200 rollouts per task, 8,000 in all). Each task serves
``agentview`` and ``robot0_eye_in_hand``, the 8-D state and 7-D delta end-effector action of
:mod:`geoalign_rl.envs.libero`, and the suite's policy-step budget after 10 settle steps
(:data:`~geoalign_rl.envs.libero.SUITE_MAX_STEPS`, owned by the env's config: 220 / 280 / 300 /
520 / 400).

Example:
    >>> from geoalign_rl.tasks.registry import get_task, suite_tasks
    >>> spec = get_task("libero_object/pick_up_the_alphabet_soup_and_place_it_in_the_basket")
    >>> spec.instruction, spec.max_episode_steps, spec.cameras
    ('pick up the alphabet soup and place it in the basket', 280, ('agentview', 'robot0_eye_in_hand'))
    >>> len(suite_tasks("libero_all")), suite_tasks("libero_10")[0]
    (40, 'libero_10/LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket')
"""

from __future__ import annotations

from typing import Any

from geoalign_rl.config import ConfigError
from geoalign_rl.envs.libero import SUITE_MAX_STEPS, LiberoConfig, LiberoEnv
from geoalign_rl.tasks.libero.task_names import LIBERO_TASK_NAMES
from geoalign_rl.tasks.registry import BENCHMARK_SUITES, TaskSpec, register_task

__all__ = ["LIBERO_TASK_NAMES", "LIBERO_SUITES", "SUITE_MAX_STEPS", "CONTROL_MODE", "instruction_of", "make_libero_task",
           "libero_table"]

LIBERO_SUITES = tuple(SUITE_MAX_STEPS)
CONTROL_MODE = "osc_pose"  # robosuite OSC_POSE: delta eef position + axis-angle, gripper (-1 open, +1 close)
_CAMERAS = ("agentview", "robot0_eye_in_hand")
_TITLES = {"libero_spatial": "LIBERO-Spatial", "libero_object": "LIBERO-Object", "libero_goal": "LIBERO-Goal",
           "libero_10": "LIBERO-Long (LIBERO-10)", "libero_90": "LIBERO-90"}  # fmt: skip


def instruction_of(name: str) -> str:
    """LIBERO's instruction of a task name (its rule: drop the ``SCENEk_`` prefix, ``_`` -> space).

    >>> instruction_of("KITCHEN_SCENE10_close_the_top_drawer_of_the_cabinet")
    'close the top drawer of the cabinet'
    """
    if name[:1].isupper():  # LIBERO-100 names carry a scene prefix
        name = name[name.find("SCENE") + len("SCENE") :].split("_", 1)[1]
    return name.replace("_", " ")


def libero_table(records) -> str:
    """The paper's LIBERO table (Spatial, Object, Goal, Long, Avg.) of episode records, Wilson 95% cells.

    One row per variant; a suite's cell pools its episodes, ``Avg.`` pools all four suites' (the
    unweighted suite average when every suite has the same number of rollouts, as in the protocol).
    Records of other tasks are ignored; ``""`` when there are none.

    >>> recs = [{"variant": "v", "task": f"{s}/t", "seed": i, "success": i % 2 == 0}
    ...         for s in ("libero_spatial", "libero_10") for i in range(4)]
    >>> print(libero_table(recs))
    | Variant | Spatial | Object | Goal | Long | Avg. |
    | --- | --- | --- | --- | --- | --- |
    | v | 50.0 [15.0, 85.0] | - | - | 50.0 [15.0, 85.0] | 50.0 [21.5, 78.5] |
    """
    from geoalign_rl.reporting.success_table import Cell

    columns = {"libero_spatial": "Spatial", "libero_object": "Object", "libero_goal": "Goal", "libero_10": "Long"}
    counts: dict[str, dict[str, list[int]]] = {}
    for r in records:
        suite = str(r["task"]).split("/", 1)[0]
        if suite not in columns:
            continue
        row = counts.setdefault(str(r.get("variant", "policy")), {c: [0, 0, 0] for c in [*columns, "avg"]})
        for column in (suite, "avg"):
            row[column][0] += bool(r["success"])
            row[column][1] += 1
            row[column][2] += bool(r.get("demo_seed", False))  # Cell.on_demo_seeds: not held out
    if not counts:
        return ""
    lines = ["| Variant | " + " | ".join([*columns.values(), "Avg."]) + " |", "| --- " * (len(columns) + 2) + "|"]
    for variant, row in counts.items():
        lines.append(f"| {variant} | " + " | ".join(str(Cell(*row[c])) for c in [*columns, "avg"]) + " |")
    return "\n".join(lines)


def make_libero_task(spec: TaskSpec, **overrides: Any):
    """Factory of every LIBERO task: a :class:`~geoalign_rl.envs.libero.LiberoEnv`.

    ``overrides`` are :class:`~geoalign_rl.envs.libero.LiberoConfig` fields plus ``preset``
    (``"cpu"`` or ``"paper"``), ``instruction``, ``device`` and ``control_mode`` (only ``osc_pose``).
    """
    preset = overrides.pop("preset", "cpu")
    control_mode = overrides.pop("control_mode", CONTROL_MODE)
    if control_mode != CONTROL_MODE:
        raise ConfigError(f"control_mode={control_mode!r} is invalid for {spec.id}: LIBERO serves only {CONTROL_MODE!r}")
    passthrough = {k: overrides.pop(k) for k in ("instruction", "device") if k in overrides}
    fields = {"cameras": spec.cameras, "max_episode_steps": spec.max_episode_steps, **spec.env_kwargs, **overrides}
    config = LiberoConfig.from_preset(preset, **fields)
    passthrough.setdefault("instruction", spec.instruction)
    return LiberoEnv(spec.suite, spec.name, config=config, **passthrough)


for _suite, _names in LIBERO_TASK_NAMES.items():
    for _index, _name in enumerate(_names):
        register_task(
            TaskSpec(
                id=f"{_suite}/{_name}",
                suite=_suite,
                instruction=instruction_of(_name),
                cameras=_CAMERAS,
                max_episode_steps=SUITE_MAX_STEPS[_suite],
                control_mode=CONTROL_MODE,
                factory=make_libero_task,
                description=f"{_TITLES[_suite]} task {_index}",
            )
        )

_PROTOCOL = ("libero_spatial", "libero_object", "libero_goal", "libero_10")  # the paper's four suites
for _suite in _PROTOCOL:
    BENCHMARK_SUITES.setdefault(_suite, tuple(f"{_suite}/{n}" for n in LIBERO_TASK_NAMES[_suite]))
BENCHMARK_SUITES.setdefault("libero_all", tuple(t for s in _PROTOCOL for t in BENCHMARK_SUITES[s]))
