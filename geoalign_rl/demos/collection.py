"""Collecting demonstrations with a task's expert into a store, resumably.

:func:`collect` tops a store up to ``num`` successful demonstrations of one task. It tries seeds
``seed, seed + 1, ...`` in rounds, skipping every seed the store already tried for that task
(committed or failed), so an interrupted collection resumes where it stopped and the expert's success rate over
all attempts stays in the manifest.

Experts by task:

* ``maniskill/<EnvId>`` with a ManiSkill motion planner
  (:data:`geoalign_rl.tasks.maniskill.experts.PLANNER_TASKS`): plan a round of seeds in a numpy-1
  subprocess, convert the successful plans to the policy's control mode, replay them in
  :func:`geoalign_rl.tasks.make_env` with every camera and depth (:func:`import_maniskill`).
* ``aloha/<name>`` with a scripted end-effector expert (:mod:`geoalign_rl.tasks.aloha.experts`):
  its joint-space action sequence for each seed is replayed in ``make_env(task)`` and kept if the
  task is solved there.
* any task with a scripted expert registered through :func:`register_policy_expert`
  (``make_expert(env) -> policy``, ``policy(td) -> action``): the policy is run in
  ``make_env(task)`` on each seed and recorded (:func:`~geoalign_rl.demos.recording.record_episode`).

The paper's data regime (its real-robot appendix: 40 demonstrations each for the first three ALOHA
tasks, 10 each for the five plate tasks) is ``DATA_REGIMES["paper"]``, used when ``num`` is not
given with the ``paper`` preset.

Example:
    >>> CollectConfig(task="maniskill/PickCube-v1", num=5).seeds_per_round
    10
    >>> CollectConfig.from_preset("paper", task="aloha/transparent_bottle").num
    40
    >>> CollectConfig(task="maniskill/PickCube-v1", num=0)
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: CollectConfig.num=0 is invalid: expected a positive number of demonstrations
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, ClassVar

import torch

from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.demos.store import DemoWriter
from geoalign_rl.progress import get_logger

__all__ = ["CollectConfig", "CollectReport", "collect", "register_policy_expert", "DATA_REGIMES"]

log = get_logger("geoalign_rl.demos.collection")

# Demonstrations per task. "paper": the real-robot data regime of the paper's evaluation appendix
# ("The first three tasks use 40 collected training trajectories each, and the five plate-relative
# placement tasks use 10"); ids are the ALOHA geometry suite's (tasks/aloha/).
DATA_REGIMES: dict[str, dict[str, int]] = {
    "paper": {
        "aloha/clear_tape": 40,
        "aloha/transparent_bottle": 40,
        "aloha/tape_roll_insertion": 40,
        "aloha/plate_front": 10,
        "aloha/plate_behind": 10,
        "aloha/plate_left": 10,
        "aloha/plate_right": 10,
        "aloha/plate_top": 10,
    },
}

# task id -> make_expert(env) -> policy(td) -> action; filled by the suites that script experts
_POLICY_EXPERTS: dict[str, Callable[[Any], Callable]] = {}


def register_policy_expert(task_id: str, make_expert: Callable[[Any], Callable]) -> None:
    """Registers a scripted expert for ``task_id``: ``make_expert(env)`` returns ``policy(td) -> action``."""
    _POLICY_EXPERTS[task_id] = make_expert


@dataclasses.dataclass
class CollectConfig(PresetConfig):
    """What :func:`collect` gathers and how it records it."""

    # What to collect.
    task: str = "maniskill/PickCube-v1"  # task id (see `geoalign tasks list`)
    num: int | None = None  # successful demonstrations wanted; None: DATA_REGIMES[regime][task]
    seed: int = 0  # first seed tried
    max_attempts: int | None = None  # stop after this many seeds tried in all; None: 3 * num + 10
    regime: str | None = None  # data regime that gives `num` when it is None ("paper")
    # How it is recorded (None: the task's defaults).
    control_mode: str | None = None  # the policy's action space
    cameras: tuple[str, ...] | None = None  # cameras to record
    image_size: int | tuple[int, int] | None = None  # None: the env preset's (128 cpu, 224 paper)
    camera_zoom: dict[str, float] | None = None  # MuJoCo envs: {camera: zoom factor} (MujocoConfig.camera_zoom)
    depth: bool = True  # record metric depth per camera (the geometry pipeline needs it)
    oracle: bool = False  # append the task objects' poses to the state (privileged; ALOHA, ManiSkill ORACLE_OBJECTS)
    oracle_tcp: bool = False  # ALOHA, with oracle: also each arm's TCP position (AlohaConfig.oracle_tcp)
    env_preset: str = "cpu"  # the env's preset (image size)
    # DART noise injection (ALOHA's scripted experts, registered policy experts): the std (rad) of the
    # correlated noise added to the executed arm-joint targets (grippers untouched); frames keep the
    # expert's action. 0: none.
    action_noise: float = 0.0
    noise_correlation: float = 0.9  # step-to-step correlation of that noise, in [0, 1)
    # ALOHA: perturbed starts, the std (rad) of the noise on each arm's joints at reset
    # (AlohaConfig.start_pose_noise; the expert plans from the perturbed start). 0: the fixed start.
    start_pose_noise: float = 0.0
    # Resuming.
    seeds_per_round: int = 10  # seeds per planner run; episodes are committed one by one

    PRESETS: ClassVar[dict] = {
        # Paper: its data regime (evaluation appendix) and image size (Table tab:training_config, 224).
        "paper": {"regime": "paper", "env_preset": "paper"},
        # CPU default: 5 demonstrations at 128 x 128 unless `num` says otherwise.
        "cpu": {"num": 5},
    }

    def __post_init__(self):
        check(isinstance(self.task, str) and self.task.count("/") == 1, "task", self.task, "'<suite>/<name>'")
        if self.num is None and self.regime is not None:
            check(self.regime in DATA_REGIMES, "regime", self.regime, f"one of {sorted(DATA_REGIMES)}")
            regime = DATA_REGIMES[self.regime]
            check(self.task in regime, "task", self.task,
                  f"a task of the {self.regime!r} data regime ({sorted(regime)}), or an explicit num")
            self.num = regime[self.task]
        check(self.num is not None, "num", self.num, "a number of demonstrations (or a regime that names this task)")
        check(self.num > 0, "num", self.num, "a positive number of demonstrations")
        check(self.seed >= 0, "seed", self.seed, "a non-negative seed")
        check(not self.oracle or self.task.startswith(("aloha/", "maniskill/")), "oracle", self.oracle,
              f"False for {self.task!r}: the oracle observation exists for aloha/ and maniskill/ tasks only")
        check(not self.oracle_tcp or (self.oracle and self.task.startswith("aloha/")), "oracle_tcp", self.oracle_tcp,
              f"False for {self.task!r} with oracle={self.oracle}: the TCP entries extend ALOHA's oracle state "
              "(ManiSkill's state has its TCP pose already)")
        if self.oracle and self.task.startswith("maniskill/"):
            from geoalign_rl.envs.maniskill import oracle_layout

            oracle_layout(self.task.split("/", 1)[1])  # a clear error for a ManiSkill task without it
        check(not self.camera_zoom or self.task.startswith("aloha/"), "camera_zoom", self.camera_zoom,
              f"None for {self.task!r}: camera zoom exists for the MuJoCo (aloha/) tasks only")
        check(isinstance(self.action_noise, (int, float)) and math.isfinite(self.action_noise) and self.action_noise >= 0,
              "action_noise", self.action_noise, "a finite std >= 0 (radians)")
        check(0 <= self.noise_correlation < 1, "noise_correlation", self.noise_correlation, "a number in [0, 1)")
        check(not self.start_pose_noise or self.task.startswith("aloha/"), "start_pose_noise", self.start_pose_noise,
              f"0 for {self.task!r}: perturbed starts exist for the aloha/ tasks only")
        check(not self.action_noise or not self.task.startswith("maniskill/"), "action_noise", self.action_noise,
              f"0 for {self.task!r}: ManiSkill's motion-planner demonstrations are not recorded with injected noise "
              "(the ALOHA experts and registered policy experts are)")
        if self.max_attempts is None:
            self.max_attempts = 3 * self.num + 10
        check(self.max_attempts >= self.num, "max_attempts", self.max_attempts, f">= num ({self.num})")
        check(self.seeds_per_round > 0, "seeds_per_round", self.seeds_per_round, "a positive integer")
        if self.cameras is not None:
            self.cameras = tuple(self.cameras)
        if isinstance(self.image_size, list):
            self.image_size = tuple(self.image_size)

    def env_overrides(self) -> dict[str, Any]:
        """The ``make_env`` overrides this config asks for."""
        out: dict[str, Any] = {"depth": self.depth, "preset": self.env_preset}
        if self.oracle:
            out["oracle"] = True
        if self.oracle_tcp:
            out["oracle_tcp"] = True
        if self.start_pose_noise:
            out["start_pose_noise"] = self.start_pose_noise
        for name in ("control_mode", "cameras", "image_size", "camera_zoom"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out


@dataclasses.dataclass
class CollectReport:
    """The store's state after :func:`collect`."""

    root: Path
    episodes: int  # successful episodes in the store
    attempts: int  # seeds tried in all (this run and earlier ones)
    added: int  # successful episodes committed by this run

    @property
    def success_rate(self) -> float:
        return self.episodes / max(self.attempts, 1)


# What a top-up must share with the store's episodes, and the value of a store recorded before the setting existed.
_TOP_UP_SETTINGS = {"camera_zoom": None, "start_pose_noise": 0.0, "action_noise": 0.0, "noise_correlation": 0.9,
                    "oracle": False, "oracle_tcp": False}


def _check_top_up(config: CollectConfig, recorded: dict[str, Any], out: Path, episodes: int) -> None:
    """Raises :class:`ConfigError` where ``config`` records otherwise than the store's ``recorded`` collect config
    (the zoom, the start and DART noise, the oracle entries): one store, one setting."""
    for name, before in _TOP_UP_SETTINGS.items():
        if name == "noise_correlation" and not config.action_noise:
            continue  # no noise: its correlation is unused
        was, now = recorded.get(name, before), getattr(config, name)
        if name == "camera_zoom":
            was, now = was or None, now or None
        elif name in ("oracle", "oracle_tcp"):
            was, now = bool(was), bool(now)
        else:
            was, now = float(was), float(now)
        if was != now:
            raise ConfigError(f"{name}={getattr(config, name)!r} is invalid for {out}: expected {was!r}, what its "
                              f"{episodes} episodes were recorded with (or another --out)")


def collect(config: CollectConfig, out: str | os.PathLike) -> CollectReport:
    """Tops the store at ``out`` up to ``config.num`` successful demonstrations of ``config.task``."""
    from geoalign_rl.tasks.registry import get_task

    spec = get_task(config.task)  # a clear KeyError for an unknown task
    out = Path(out)
    if (out / "manifest.json").exists():  # topping up: what no schema records must match the store's, checked here
        with DemoWriter(out) as writer:
            recorded = writer.manifest.get("collection", {}).get("collect", {})
            if writer.num_episodes:
                _check_top_up(config, recorded, out, writer.num_episodes)
    with DemoWriter(out, metadata={"collect": config.to_dict()}) as writer:
        before = _successes(writer, config.task)
    seed = config.seed
    while True:
        with DemoWriter(out) as writer:
            have, attempted = _successes(writer, config.task), writer.attempted_seeds(config.task)
        if have >= config.num or len(attempted) >= config.max_attempts:
            break
        # never more seeds than demonstrations still needed: each seed gives at most one
        budget = min(config.seeds_per_round, config.num - have, config.max_attempts - len(attempted))
        seeds = []
        while len(seeds) < budget:
            if seed not in attempted:
                seeds.append(seed)
            seed += 1
        log.info("%s: %d/%d demonstrations, trying seeds %d..%d", config.task, have, config.num, seeds[0], seeds[-1])
        _collect_round(spec, config, seeds, out)
    with DemoWriter(out) as writer:
        have, tried = _successes(writer, config.task), len(writer.attempted_seeds(config.task))
    if have < config.num:
        log.warning("%s: only %d/%d demonstrations after %d attempts (max_attempts=%d)",
                    config.task, have, config.num, tried, config.max_attempts)
    return CollectReport(root=out, episodes=have, attempts=tried, added=have - before)


def _successes(writer: DemoWriter, task: str) -> int:
    return sum(e.success and e.task == task for e in writer.episodes)


def _collect_round(spec, config: CollectConfig, seeds: list[int], out: Path) -> int:
    """Runs the task's expert on ``seeds`` and commits what succeeds; returns the episodes added."""
    if config.task in _POLICY_EXPERTS:
        return _collect_with_policy(config, seeds, out)
    if spec.suite == "maniskill":
        from geoalign_rl.tasks.maniskill.experts import PLANNER_TASKS, MotionPlanningExpert

        if spec.name in PLANNER_TASKS:
            return _collect_with_planner(MotionPlanningExpert(spec.name), config, seeds, out)
    if spec.suite == "aloha":
        from geoalign_rl.tasks.aloha.experts import EXPERTS, get_expert

        if config.task in EXPERTS:
            expert = get_expert(config.task)
            if config.start_pose_noise:  # the plan starts where the replay starts
                expert.env_options = {"start_pose_noise": config.start_pose_noise}
            return _collect_with_trajectories(expert, config, seeds, out)
    raise NotImplementedError(f"no expert for task {config.task!r}: experts exist for {sorted(_expert_tasks())} "
                              "(register one with geoalign_rl.demos.register_policy_expert)")


def _expert_tasks() -> set[str]:
    from geoalign_rl.tasks.aloha.experts import EXPERTS
    from geoalign_rl.tasks.maniskill.experts import PLANNER_TASKS

    return {f"maniskill/{t}" for t in PLANNER_TASKS} | set(EXPERTS) | set(_POLICY_EXPERTS)


def _collect_with_planner(expert, config: CollectConfig, seeds: list[int], out: Path) -> int:
    from geoalign_rl.demos.maniskill_import import import_maniskill

    with tempfile.TemporaryDirectory(prefix="geoalign-plans-") as tmp:
        run = expert.run(seeds, tmp, "plans")
        with DemoWriter(out) as writer:
            for attempt in run.attempts:
                if not attempt.success:
                    writer.record_attempt(config.task, attempt.seed, False, attempt.reason)
                    _log_demo(writer, config, attempt.seed, f"dropped: {attempt.reason}")
        if run.traj_path is None:
            return 0
        overrides = config.env_overrides()
        report = import_maniskill(run.traj_path, out, task_id=config.task, source="motionplanning",
                                  control_mode=overrides.pop("control_mode", None), **overrides)
    with DemoWriter(out) as writer:
        have = _successes(writer, config.task)
    for failure in report.failed:
        log.info("%s seed %d: dropped: %s (%d/%d demonstrations)", config.task, failure["seed"], failure["reason"],
                 have, config.num)
    for name in report.committed:
        log.info("%s %s: kept, from a motion plan (%d/%d demonstrations)", config.task, name, have, config.num)
    return len(report.committed)


def _log_demo(writer: DemoWriter, config: CollectConfig, seed: int, outcome: str) -> None:
    """One progress line per tried seed: kept, or why it was dropped, and the store's count k/num."""
    log.info("%s seed %d: %s (%d/%d demonstrations)", config.task, seed, outcome, _successes(writer, config.task),
             config.num)


def _noise(config: CollectConfig, env) -> dict[str, Any]:
    """``record_episode``'s noise-injection arguments: the config's noise on the arm joints (no gripper;
    every dim of an env that does not name its action dims)."""
    if not config.action_noise:
        return {}
    layout = getattr(env, "action_layout", None)  # the project's envs name their action dims
    arm = None if layout is None else [i for i, name in enumerate(layout) if not name.endswith("gripper")]
    return {"action_noise": config.action_noise, "noise_correlation": config.noise_correlation, "noise_dims": arm}


def _noise_record(config: CollectConfig) -> dict[str, float]:
    """What an episode's record says about the noise it was collected with (nothing when none)."""
    if not config.action_noise:
        return {}
    return {"action_noise": config.action_noise, "noise_correlation": config.noise_correlation}


def _collect_with_trajectories(expert, config: CollectConfig, seeds: list[int], out: Path) -> int:
    """Scripted experts that plan a whole action sequence per seed (``expert.joint_trajectory``),
    e.g. the ALOHA end-effector experts, replayed in the task's env (where its success decides)."""
    from geoalign_rl.demos.recording import record_episode
    from geoalign_rl.tasks import make_env

    env = make_env(config.task, **config.env_overrides())
    added = 0
    try:
        with DemoWriter(out) as writer:
            for seed in seeds:
                actions, info = expert.joint_trajectory(seed)
                if not bool(info.get("success", True)):
                    writer.record_attempt(config.task, seed, False, "the scripted run did not solve the task")
                    _log_demo(writer, config, seed, "dropped: the scripted run did not solve the task")
                    continue
                frames, success = record_episode(env, seed, actions=torch.as_tensor(actions, dtype=torch.float32),
                                                 **_noise(config, env))
                if not success:
                    writer.record_attempt(config.task, seed, False, "replaying the scripted actions did not solve the task")
                    _log_demo(writer, config, seed, "dropped: replaying the scripted actions did not solve the task")
                    continue
                writer.add_episode(frames, task=config.task, seed=seed, success=True, instruction=env.instruction,
                                   extra={"source": "scripted", "expert": type(expert).__name__,
                                          **_noise_record(config)})
                _log_demo(writer, config, seed, "kept")
                added += 1
    finally:
        expert.close()
        env.close()
    return added


def _collect_with_policy(config: CollectConfig, seeds: list[int], out: Path) -> int:
    from geoalign_rl.demos.recording import record_episode
    from geoalign_rl.tasks import make_env

    env = make_env(config.task, **config.env_overrides())
    added = 0
    try:
        policy = _POLICY_EXPERTS[config.task](env)
        extra = {"source": "scripted", **_noise_record(config)}
        with DemoWriter(out) as writer:
            for seed in seeds:
                frames, success = record_episode(env, seed, policy=policy, stop_on_success=False, **_noise(config, env))
                if not success:
                    writer.record_attempt(config.task, seed, False, "scripted expert did not solve the task")
                    _log_demo(writer, config, seed, "dropped: scripted expert did not solve the task")
                    continue
                writer.add_episode(frames, task=config.task, seed=seed, success=True, instruction=env.instruction,
                                   extra=extra)
                _log_demo(writer, config, seed, "kept")
                added += 1
    finally:
        env.close()
    return added
