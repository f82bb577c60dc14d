"""Evaluation episodes of a policy on a (batched) env, as one record per episode.

:func:`evaluate` runs a TorchRL :class:`~torchrl.collectors.Collector` with
``trajs_per_batch`` (whole trajectories only) and ``traj_format="cat"`` on the env, with an
:class:`EpisodeSchedule` transform that gives the k-th episode to start the seed ``seed + k``
(through :data:`~geoalign_rl.keys.SEED` in the reset tensordict) and stamps every step with a
wall clock. So:

* every scheduled seed ``seed .. seed + N - 1`` is run exactly once and counted once: a record is
  made from a whole trajectory (reset to done), keyed by its seed;
* a finished sub-env never steps on in its old episode: the collector resets it. Sub-envs that
  free up once all N seeds have started run unscheduled episodes (seeds ``>= seed + N``) until the
  last scheduled one ends; those are never counted;
* the same ``seed`` gives the same scenes, and with a deterministic policy the same episodes, for
  any number of sub-envs, as long as the policy's output for a row does not depend on the other rows
  of the batch (a batched matrix product rounds differently from a single row's:
  :class:`~geoalign_rl.policy.rowwise_actor.RowwiseActor` runs the GeoAlign actor row by row) nor on
  the number of torch threads, which must stay the same.

Example:
    >>> from geoalign_rl.tasks import make_env
    >>> env = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), max_episode_steps=3)
    >>> records = evaluate(env, None, num_episodes=2, seed=7, task="aloha/transfer_cube")
    >>> [(r.seed, r.steps, r.success) for r in records]
    [(7, 3, False), (8, 3, False)]
    >>> env.close()
"""

from __future__ import annotations

import json
import numbers
import os
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TransformedEnv
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import ExplorationType

from geoalign_rl import keys
from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.progress import get_logger

__all__ = ["EpisodeRecord", "EvaluationConfig", "EpisodeSchedule", "evaluate", "evaluate_to_log", "check_provenance",
           "summarize"]

log = get_logger(__name__)

_SEED = "a non-negative integer"  # what every seed entering here must be (the envs read -1 as "no seed")


def _is_seed(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 0


@dataclass
class EvaluationConfig(PresetConfig):
    """How many evaluation episodes, from which seed."""

    num_episodes: int = 4  # episodes per task
    seed: int = 0  # episode k uses seed `seed + k`
    max_steps: int | None = None  # hard cap per episode on top of the env's budget (None: the env's)

    PRESETS: ClassVar[dict] = {
        # Paper, evaluation protocol: 20 trials per ALOHA task (200 per LIBERO task).
        "paper": {"num_episodes": 20},
        "cpu": {},
    }

    def __post_init__(self):
        check(self.num_episodes > 0, "num_episodes", self.num_episodes, "a positive integer")
        check(_is_seed(self.seed), "seed", self.seed, _SEED)
        check(self.max_steps is None or self.max_steps > 0, "max_steps", self.max_steps, "None or > 0")


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode."""

    task: str  # task id
    seed: int  # the seed the episode was reset with
    success: bool  # the success condition held at some step of the episode
    steps: int  # env steps taken
    episode_return: float  # sum of rewards
    wall_time: float  # seconds from the reset to the last step (policy + env)
    # Peak per-step reward. With a staged dense reward normalized to [0, 1] (the ALOHA tasks: reach,
    # grasp, carry, success), the furthest stage the episode reached, which separates policies that
    # all fail. None in logs written before this field existed.
    max_reward: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class EpisodeSchedule(Transform):
    """Gives each starting episode the next seed of ``first_seed, first_seed + 1, ...``; stamps a clock.

    Works on single and batched envs: on a reset, the sub-envs being reset (``_reset``, or all of
    them) get the next seeds in sub-env order under :data:`keys.SEED`, which the envs of this
    package read. Every reset and step output gets :data:`keys.WALL_CLOCK` (``time.monotonic()``).
    """

    def __init__(self, first_seed: int = 0, seeds: Sequence[int] | None = None):
        super().__init__(in_keys=[], out_keys=[keys.WALL_CLOCK])
        # Explicit seeds are handed out in order; after them (or without them) seeds count up
        # from past the largest one, so unscheduled episodes never reuse a scheduled seed.
        self.queue = [int(s) for s in seeds] if seeds is not None else []
        self.next_seed = max(self.queue) + 1 if self.queue else int(first_seed)

    def _take_seed(self) -> int:
        if self.queue:
            return self.queue.pop(0)
        self.next_seed += 1
        return self.next_seed - 1

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        batch = self.parent.batch_size
        if tensordict is None:
            tensordict = TensorDict(batch_size=batch)
        mask = tensordict.get("_reset", None)
        mask = torch.ones(batch.numel(), dtype=torch.bool) if mask is None else mask.reshape(batch.numel(), -1).any(-1)
        seeds = torch.full((batch.numel(), 1), -1, dtype=torch.int64)
        for i in torch.nonzero(mask).flatten().tolist():
            seeds[i] = self._take_seed()
        tensordict.set(keys.SEED, seeds.reshape(*batch, 1))
        return tensordict

    def _stamp(self, td: TensorDictBase) -> TensorDictBase:
        td.set(keys.WALL_CLOCK, torch.full((*td.batch_size, 1), time.monotonic(), dtype=torch.float64))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._stamp(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._stamp(next_tensordict)

    def transform_observation_spec(self, observation_spec):
        observation_spec[keys.WALL_CLOCK] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.float64, device=observation_spec.device
        )
        return observation_spec


def evaluate(
    env: EnvBase,
    policy: Callable | None,
    num_episodes: int | None = None,
    *,
    seed: int | None = None,
    task: str | None = None,
    config: EvaluationConfig | None = None,
    exploration_type: ExplorationType = ExplorationType.DETERMINISTIC,
    seeds: Sequence[int] | None = None,
    on_record: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Runs ``num_episodes`` episodes of ``policy`` on ``env``; one record per seed, in seed order.

    Args:
        env: a TorchRL env of this package, single or batched (``make_batched_env``), without
            transforms of its own (the seed schedule must reach its reset); an ``InitTracker`` is
            added here. It is not closed here.
        policy: a TensorDict policy (e.g. a ``TensorDictModule``); ``None`` samples random actions
            from the action spec.
        num_episodes, seed: override ``config``'s (episode k is reset with seed ``seed + k``).
        task: the task id written in the records (default: the env's ``task_id`` attribute, or "").
        config: an :class:`EvaluationConfig` (default: its ``cpu`` preset).
        exploration_type: the exploration mode of the policy (deterministic by default).
        seeds: run exactly these seeds instead of ``seed .. seed + num_episodes - 1`` (a resumed
            evaluation passes the seeds its log lacks).
        on_record: called with each record the moment its episode ends (e.g. to append it to an
            :class:`~geoalign_rl.reporting.episode_log.EpisodeLog`).
    """
    from torchrl.collectors import Collector

    check(seed is None or _is_seed(seed), "seed", seed, _SEED, owner="evaluate")
    config = config or EvaluationConfig.from_preset("cpu")
    overrides = {k: v for k, v in (("num_episodes", num_episodes), ("seed", seed)) if v is not None}
    config = config.replace(**overrides) if overrides else config
    if task is None:  # make_env / make_batched_env set task_id (batched envs raise on unknown names)
        task = str(env.__dict__.get("task_id", ""))
    if seeds is not None:
        for k, s in enumerate(seeds):
            check(_is_seed(s), f"seeds[{k}]", s, _SEED, owner="evaluate")
        seeds = [int(s) for s in seeds]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds={seeds} has duplicates: each episode seed must be run once")
        if not seeds:
            return []
    schedule = EpisodeSchedule(config.seed, seeds)
    # One Compose: a schedule on top of an already-transformed env would not reach the base env's
    # reset. InitTracker marks first steps, which chunking policies (ReplanningPolicy) need.
    eval_env = TransformedEnv(env, Compose(schedule, InitTracker()), auto_unwrap=False)
    num_envs = max(env.batch_size.numel(), 1)
    wanted = set(seeds) if seeds is not None else set(range(config.seed, config.seed + config.num_episodes))
    records: dict[int, EpisodeRecord] = {}
    collector = Collector(
        eval_env,
        policy,
        frames_per_batch=num_envs,  # poll after every (batched) step
        total_frames=-1,
        trajs_per_batch=1,  # yield each whole trajectory as soon as it ends
        traj_format="cat",
        max_frames_per_traj=config.max_steps,
        exploration_type=exploration_type,
    )
    try:
        for batch in collector:
            for traj in _split(batch):
                record = _record(traj, task)
                if record.seed in wanted and record.seed not in records:
                    records[record.seed] = record
                    log.debug("episode %s", record)
                    if on_record is not None:
                        on_record(record)
            if len(records) == len(wanted):
                break
    finally:
        collector.shutdown(close_env=False)
    return [records[s] for s in sorted(records)]


def _split(batch: TensorDictBase) -> list[TensorDictBase]:
    """The trajectories of a ``traj_format="cat"`` batch, by ``("collector", "traj_ids")``."""
    batch = batch.reshape(-1)
    ids = batch.get(("collector", "traj_ids")).reshape(-1)
    return [batch[ids == i] for i in torch.unique_consecutive(ids).tolist()]


def _record(traj: TensorDictBase, task: str) -> EpisodeRecord:
    seed = int(traj.get(keys.SEED)[0].reshape(-1)[0])
    start = float(traj.get(keys.WALL_CLOCK)[0].reshape(-1)[0])
    end = float(traj.get((keys.NEXT, keys.WALL_CLOCK))[-1].reshape(-1)[0])
    return EpisodeRecord(
        task=task,
        seed=seed,
        success=bool(traj.get((keys.NEXT, keys.SUCCESS)).any()),
        steps=int(traj.shape[0]),
        episode_return=float(traj.get((keys.NEXT, keys.REWARD)).sum()),
        wall_time=end - start,
        max_reward=float(traj.get((keys.NEXT, keys.REWARD)).max()),
    )


def summarize(records: list[EpisodeRecord]) -> dict[str, float]:
    """Success rate, mean return, mean steps and total wall time of ``records``.

    >>> summarize([EpisodeRecord("t", 0, True, 10, 1.0, 0.5), EpisodeRecord("t", 1, False, 20, 0.0, 0.5)])
    {'episodes': 2, 'success_rate': 0.5, 'mean_return': 0.5, 'mean_steps': 15.0, 'wall_time': 1.0}
    """
    if not records:
        raise ValueError("records=[] is invalid: expected at least one EpisodeRecord")
    n = len(records)
    return {
        "episodes": n,
        "success_rate": sum(r.success for r in records) / n,
        "mean_return": sum(r.episode_return for r in records) / n,
        "mean_steps": sum(r.steps for r in records) / n,
        "wall_time": sum(r.wall_time for r in records),
    }


def evaluate_to_log(
    env: EnvBase,
    policy: Callable | None,
    log_path: str | os.PathLike,
    *,
    task: str,
    num_episodes: int,
    seed: int = 0,
    shard: tuple[int, int] = (0, 1),
    extra: dict[str, Any] | None = None,
    provenance: dict[str, Any] | None = None,
    sibling_logs: Sequence[str | os.PathLike] = (),
    demo_seeds: Collection[int] = (),
) -> list[dict[str, Any]]:
    """Evaluates the seeds ``seed .. seed + num_episodes - 1`` of ``task`` that ``log_path`` lacks.

    Each episode is appended to the :class:`~geoalign_rl.reporting.episode_log.EpisodeLog` the moment
    it ends, so an interrupted evaluation resumes where it stopped and never counts an episode twice.
    With ``shard=(i, n)`` only the seeds whose index is ``i`` modulo ``n`` run (their logs merge with
    :func:`~geoalign_rl.reporting.episode_log.merge_logs`).

    One process must write ``log_path`` at a time (:func:`~geoalign_rl.evaluation_job.run_evaluation`
    holds a :func:`~geoalign_rl.run_lock.run_lock` for it): the duplicate check and the append of each
    record are then one step.

    Args:
        extra: fields added to every record (e.g. ``variant``, ``checkpoint``).
        provenance: what produces the episodes (e.g. the checkpoint digest, ``replan_every``,
            ``max_steps``, ``variant``), stored in every record as ``provenance`` with ``seed``
            (the first seed) added. Before anything runs, records of ``task`` already in ``log_path``
            or ``sibling_logs`` must carry the same provenance (see :func:`check_provenance`), so
            episodes of two checkpoints or settings never pool into one row. ``None``: no check,
            records without provenance (the old behaviour).
        sibling_logs: other logs of the same directory (e.g. the other shards) checked as well.
        demo_seeds: seeds of the policy's own demonstrations (or a fine-tuning's RL episodes) evaluated
            anyway (``allow_demo_seeds``; a long fine-tuning run's episodes reaching its evaluation seeds):
            their records get ``"demo_seed": true``, and the tables mark the cells holding them as not
            held out (:class:`~geoalign_rl.reporting.success_table.Cell`).

    Raises:
        ConfigError: the logs hold records of ``task`` with another (or no) provenance.

    Returns:
        This shard's records for ``task`` now in the log (old and new), in seed order.
    """
    from geoalign_rl.progress import progress
    from geoalign_rl.reporting.episode_log import EpisodeLog, shard_of

    check(_is_seed(seed), "seed", seed, _SEED, owner="evaluate_to_log")
    episode_log = EpisodeLog(log_path)
    fields = dict(extra or {})
    if provenance is not None:
        provenance = _as_json({**provenance, "seed": int(seed)})
        for path in (log_path, *sibling_logs):
            check_provenance(EpisodeLog(path).records(), task, provenance, path)
        fields["provenance"] = provenance
    i, n = shard
    scheduled = [s for k, s in enumerate(range(seed, seed + num_episodes)) if shard_of(k, n) == i]
    done = episode_log.done_keys()
    todo = [s for s in scheduled if (task, s) not in done]
    if len(todo) < len(scheduled):
        log.info("%s: %d of %d episodes already in %s", task, len(scheduled) - len(todo), len(scheduled), log_path)

    # the running success rate counts this shard's episodes of ``task`` already in the log too
    tally = {"done": 0, "succeeded": 0}
    if len(todo) < len(scheduled):
        wanted_done = set(scheduled) - set(todo)
        old = [r for r in episode_log.records() if r["task"] == task and int(r["seed"]) in wanted_done]
        tally = {"done": len(old), "succeeded": sum(bool(r["success"]) for r in old)}
    bar = progress(desc=f"eval {task}", total=len(scheduled), initial=tally["done"], unit="ep")

    demo_seeds = {int(s) for s in demo_seeds}

    def append(record: EpisodeRecord) -> None:
        mark = {"demo_seed": True} if record.seed in demo_seeds else {}
        episode_log.append({**record.to_dict(), **fields, **mark})
        tally["done"] += 1
        tally["succeeded"] += bool(record.success)
        # one line per finished episode (INFO; GEOALIGN_LOG_LEVEL=WARNING silences it)
        log.info("%s seed %d: %s in %d steps; success %d/%d so far (of %d episodes)", task, record.seed,
                 "success" if record.success else "failure", record.steps, tally["succeeded"], tally["done"],
                 len(scheduled))
        bar.update(1)
        bar.set_postfix(success=f"{tally['succeeded']}/{tally['done']}")

    try:
        evaluate(env, policy, seeds=todo, task=task, on_record=append)
    finally:
        bar.close()
    wanted = set(scheduled)
    return [r for r in episode_log.records() if r["task"] == task and int(r["seed"]) in wanted]


def _as_json(value: dict[str, Any]) -> dict[str, Any]:
    """``value`` as it reads back from a log (tuples become lists), so old and new compare equal."""
    return json.loads(json.dumps(value, sort_keys=True))


def check_provenance(records: Sequence[dict[str, Any]], task: str, provenance: dict[str, Any],
                     source: str | os.PathLike) -> None:
    """Raises :class:`ConfigError` when a record of ``task`` in ``records`` (read from ``source``)
    was produced with another ``provenance``, naming every field that differs (old vs new).

    Records without provenance (written before it existed) have an unknown origin and are refused too.

    Example:
        >>> old = [{"task": "t", "seed": 0, "success": True, "provenance": {"checkpoint": "a", "max_steps": 5}}]
        >>> check_provenance(old, "t", {"checkpoint": "a", "max_steps": 5}, "log")  # same: resumes
        >>> check_provenance(old, "t", {"checkpoint": "b", "max_steps": 5}, "log")
        Traceback (most recent call last):
        ...
        geoalign_rl.config.ConfigError: log holds episodes of t from another evaluation (checkpoint: 'a' in the log vs 'b' now): use another --out, or the same settings to resume
    """
    seen: set[str] = set()
    for record in records:
        if record.get("task") != task:
            continue
        old = record.get("provenance")
        signature = json.dumps(old, sort_keys=True)
        if signature in seen:
            continue
        seen.add(signature)
        if not isinstance(old, dict):
            raise ConfigError(
                f"{source} holds episodes of {task} without provenance (written by an older geoalign): their "
                "checkpoint and settings are unknown, so new episodes cannot join them; use another --out"
            )
        new = _as_json(provenance)
        diff = [f"{k}: {old.get(k)!r} in the log vs {new.get(k)!r} now"
                for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        if diff:
            raise ConfigError(f"{source} holds episodes of {task} from another evaluation ({'; '.join(diff)}): "
                              "use another --out, or the same settings to resume")
