"""One evaluation job: a policy, on tasks and seeds, executed one way, into a resumable episode log.

:class:`EvaluationJob` says what is evaluated and how; :func:`run_evaluation` runs it and
:func:`write_report` writes the report of an evaluation directory. ``geoalign eval`` builds a job from
its flags, every worker of ``geoalign eval --workers N`` receives the job with its shard
(:mod:`geoalign_rl.distributed_evaluation`), and the ablation runs one job per variant.

A job appends one record per episode to ``OUT/<log_name>.jsonl`` (shard ``i`` of ``n``:
``OUT/<log_name>.shard-i-of-n.jsonl``) through :func:`~geoalign_rl.evaluation.evaluate_to_log`, so:

* a rerun of the same job resumes its log, and nothing is counted twice;
* every record carries its provenance (checkpoint digest, ``replan_every``, ``max_steps``, variant,
  first seed, and for a checkpoint its initial noise and ensemble decay); a job whose provenance
  differs from the records already in its log or its siblings' (``OUT/<log_name>*.jsonl``) is
  refused before anything runs;
* one process writes a log at a time: the job holds a :func:`~geoalign_rl.run_lock.run_lock` on
  ``OUT`` (a shard: on ``OUT/.shard-i-of-n``) while it runs.

Throughput, with the same records (success, steps, return) for the same seeds:

* ``num_envs=N`` runs N episodes at once: N sub-envs in ``ParallelEnv`` worker processes
  (:func:`~geoalign_rl.tasks.make_batched_env`, no more than the shard has episodes), so the envs
  step on several cores while this process runs the policy, once per batched step, on the rows that
  replan, each row alone (:class:`~geoalign_rl.policy.rowwise_actor.RowwiseActor`: a batched matrix
  product rounds differently, and the state-seeded initial noise would turn that into other episodes).
  The workers hand their results back through pipes and this process sleeps until they arrive
  (TorchRL's shared buffers would have it spin on a core the workers need), and it keeps its torch
  threads (the policy's numerics are those of ``num_envs=1``). A ``SerialEnv`` in this process was
  not chosen: it steps the envs one after another on one core, and with the policy run row by row
  it would save only some per-step overhead. ``num_envs=1`` (the default) is one env in this process, as before.
* ``skip_unread_frames=True`` renders the cameras only at the steps the policy reads them: every
  ``replan_every``-th step of an episode, the replans (``MujocoConfig.render_every``; the ALOHA tasks,
  :data:`~geoalign_rl.tasks.make.RENDER_EVERY_SUITES`; every step with ACT ensembling, which queries
  the actor every step, and for a random policy).

Example:
    >>> job = EvaluationJob(out="runs/eval", tasks=["aloha/plate_top"], episodes=2, shard=(1, 2))
    >>> job.log_path.name
    'episodes.shard-1-of-2.jsonl'
    >>> EvaluationJob(out="runs/eval", tasks=["aloha/plate_top"], episodes=0)
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: EvaluationJob.episodes=0 is invalid: expected a positive integer
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoalign_rl.config import check

__all__ = ["EvaluationJob", "run_evaluation", "check_held_out", "evaluation_lock", "write_report"]


def _is_count(value: Any, low: int) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= low


@dataclass
class EvaluationJob:
    """What one evaluation runs: which policy, on which tasks and seeds, executed how, logged where."""

    # Where: the evaluation directory and its episode log's name (OUT/<log_name>.jsonl).
    out: Path
    tasks: tuple[str, ...]  # task ids, evaluated in this order
    # What: a policy checkpoint, a `geoalign finetune` run, or neither (a uniformly random policy).
    checkpoint: Path | None = None  # geoalign train's RUN/policy, or the model.safetensors inside it
    finetuned: Path | None = None  # its base policy driven by the learned noise policy (deterministic mean)
    label: str | None = None  # the policy's name in the tables (None: its variant, or "random")
    # Which episodes: seeds seed .. seed + episodes - 1 of every task; of them, this shard's.
    episodes: int = 20
    seed: int = 0
    shard: tuple[int, int] = (0, 1)  # (i, n): the seeds whose index is i modulo n
    # How the policy is executed (None: the policy's own setting; ignored by a random policy).
    replan_every: int | None = None  # actions executed per predicted chunk (finetuned: as in training)
    max_steps: int | None = None  # cap on steps per episode (None: the task's budget)
    ensemble_decay: float | None = None  # ACT temporal ensembling (checkpoint only)
    initial_noise: str | None = None  # where the flow sampler starts: one of INITIAL_NOISE (checkpoint only)
    # How fast (the records stay those of one env rendering every step; see the module docstring).
    num_envs: int = 1  # episodes at once, in ParallelEnv worker processes (1: one env in this process)
    skip_unread_frames: bool = False  # render only the steps the policy reads (its replans; ALOHA tasks)
    # Extras.
    record: int = 0  # rerun recordings of the first N seeds of each task (shard 0 writes them; needs checkpoint)
    log_name: str = "episodes"
    # Seeds the policy's demonstrations were collected on (its config.json's demo_seeds) are refused:
    # a score on them is not a held-out score. True scores them anyway (e.g. to compare with the training seeds),
    # their records marked "demo_seed" and their cells in results.md "not held out".
    allow_demo_seeds: bool = False

    def __post_init__(self):
        from geoalign_rl.policy.config import INITIAL_NOISE

        self.out = Path(self.out)
        self.tasks = (self.tasks,) if isinstance(self.tasks, str) else tuple(self.tasks)
        self.checkpoint = None if self.checkpoint is None else Path(self.checkpoint)
        self.finetuned = None if self.finetuned is None else Path(self.finetuned)
        self.shard = tuple(self.shard) if isinstance(self.shard, (list, tuple)) else self.shard
        check(bool(self.tasks) and all(isinstance(t, str) and t for t in self.tasks), "tasks", self.tasks,
              "one or more task ids")
        check(self.checkpoint is None or self.finetuned is None, "finetuned", self.finetuned,
              f"None when checkpoint={str(self.checkpoint)!r} is given (one policy per job)")
        check(self.label is None or isinstance(self.label, str), "label", self.label, "None or a name")
        check(_is_count(self.episodes, 1), "episodes", self.episodes, "a positive integer")
        check(_is_count(self.seed, 0), "seed", self.seed, "a non-negative integer")
        pair = isinstance(self.shard, tuple) and len(self.shard) == 2 and all(_is_count(v, 0) for v in self.shard)
        check(pair and self.shard[0] < self.shard[1], "shard", self.shard, "(i, n) with integers 0 <= i < n")
        for name in ("replan_every", "max_steps"):
            value = getattr(self, name)
            check(value is None or _is_count(value, 1), name, value, "None or a positive integer")
        check(self.ensemble_decay is None or (isinstance(self.ensemble_decay, numbers.Real)
                                              and math.isfinite(self.ensemble_decay)),
              "ensemble_decay", self.ensemble_decay, "None or a finite number")
        check(self.initial_noise is None or self.initial_noise in INITIAL_NOISE, "initial_noise", self.initial_noise,
              f"None or one of {INITIAL_NOISE}")
        check(_is_count(self.num_envs, 1), "num_envs", self.num_envs, "a positive integer")
        check(isinstance(self.skip_unread_frames, bool), "skip_unread_frames", self.skip_unread_frames, "True or False")
        check(_is_count(self.record, 0), "record", self.record, "a non-negative integer")
        check(self.record == 0 or self.checkpoint is not None, "record", self.record,
              "0 without a checkpoint (a random or finetuned policy has no intermediates to record)")
        check(isinstance(self.log_name, str) and bool(self.log_name) and "/" not in self.log_name, "log_name",
              self.log_name, "a file name without .jsonl, e.g. 'episodes'")
        check(isinstance(self.allow_demo_seeds, bool), "allow_demo_seeds", self.allow_demo_seeds, "True or False")

    @property
    def log_path(self) -> Path:
        """This job's episode log: ``OUT/<log_name>.jsonl``, or ``OUT/<log_name>.shard-i-of-n.jsonl``."""
        i, n = self.shard
        return self.out / (f"{self.log_name}.jsonl" if n == 1 else f"{self.log_name}.shard-{i}-of-{n}.jsonl")


@contextlib.contextmanager
def evaluation_lock(job: EvaluationJob) -> Iterator[None]:
    """Holds the lock of ``job``'s log: ``OUT`` for the whole run, ``OUT/.shard-i-of-n`` for a shard.

    A second evaluation writing the same log is refused (:class:`~geoalign_rl.run_lock.RunLockedError`)
    while one runs.
    """
    from geoalign_rl.run_lock import RunLockedError, run_lock

    i, n = job.shard
    lock_dir = job.out if n == 1 else job.out / f".shard-{i}-of-{n}"
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(run_lock(lock_dir))
        except RunLockedError:
            holder = (lock_dir / ".lock").read_text().strip() or "unknown"
            raise RunLockedError(f"{job.out} is being evaluated by another geoalign eval (pid {holder}): wait for it "
                                 "to finish, or use another --out") from None
        yield


def run_evaluation(job: EvaluationJob, *, report: bool = True) -> str | None:
    """Runs ``job`` (resuming its log) under :func:`evaluation_lock`; then, with ``report``, writes the
    report of every log in ``job.out`` (:func:`write_report`) and returns it."""
    check_held_out(job)
    with evaluation_lock(job):
        _run(job)
        return write_report(job.out) if report else None


def _training_seeds(job: EvaluationJob) -> dict[str, set[int]] | None:
    """The seeds the job's policy was trained on, per task: a checkpoint's demonstration seeds; a finetuned
    run's base policy's and its RL episodes' (:func:`~geoalign_rl.finetune.dsrl.read_training_seeds`);
    ``None`` when unrecorded (or a random policy)."""
    from geoalign_rl.policy.checkpoint import read_demo_seeds

    if job.checkpoint is not None:
        return read_demo_seeds(job.checkpoint)
    if job.finetuned is None:
        return None
    from geoalign_rl.finetune.dsrl import read_training_seeds

    seen = read_demo_seeds(job.finetuned / "base_policy")
    if seen is None:
        return None
    seen = {task: set(seeds) for task, seeds in seen.items()}
    for task, seeds in (read_training_seeds(job.finetuned) or {}).items():
        seen.setdefault(task, set()).update(seeds)
    return seen


def check_held_out(job: EvaluationJob) -> None:
    """Refuses a job whose seeds include those of the policy's own demonstrations, unless
    ``job.allow_demo_seeds``: one clear error naming the task, the overlap and a seed past them.

    The seeds are those :func:`~geoalign_rl.policy.checkpoint.read_demo_seeds` gives (a finetuned run:
    its base policy's and its RL episodes'); a checkpoint written before the record existed is not
    checked, with a warning.

    Raises:
        ConfigError: some evaluated seed of some task is a demonstration seed of that task.
    """
    from geoalign_rl.config import ConfigError
    from geoalign_rl.policy.checkpoint import demo_seed_overlap
    from geoalign_rl.progress import get_logger

    if (job.checkpoint is None and job.finetuned is None) or job.allow_demo_seeds:
        return
    seen = _training_seeds(job)
    whose = ("the policy's demonstrations" if job.checkpoint is not None else
             "the base policy's demonstrations and the fine-tuning's episodes")
    if seen is None:
        get_logger(__name__).warning("%s records no demonstration seeds (written before the record existed): "
                                     "whether seeds %d-%d are held out is not checked", job.checkpoint or job.finetuned,
                                     job.seed, job.seed + job.episodes - 1)
        return
    for task in job.tasks:
        overlap = demo_seed_overlap(seen.get(task, set()), job.seed, job.episodes, task, what=whose)
        if overlap:
            raise ConfigError(
                f"{overlap}, so a score there is not held out: "
                f"expected seeds they never used (e.g. --seed {max(seen[task]) + 1}), or allow_demo_seeds=True "
                "(geoalign eval --allow-demo-seeds)")


def _allowed_demo_seeds(job: EvaluationJob) -> dict[str, set[int]]:
    """``{task: the policy's demonstration seeds}`` when ``job.allow_demo_seeds`` lets them be evaluated
    (their records are marked ``demo_seed``); ``{}`` otherwise (:func:`check_held_out` refused them)."""
    return (_training_seeds(job) or {}) if job.allow_demo_seeds else {}


def _load(job: EvaluationJob) -> tuple[Any, Any, dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The job's policy: ``(policy, config, fields, provenance, env_options)``.

    ``policy`` is what the collector runs (``None``: random actions) and ``config`` its ``GeoAlignConfig``
    (checked against every env; ``None`` for a random policy); ``fields`` go into every record, and
    ``provenance`` is what produced them: a log refuses to pool another checkpoint or settings with them.
    """
    from geoalign_rl.policy.checkpoint import weights_digest
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.policy.rowwise_actor import RowwiseActor

    def executed(actor: Any, replan_every: int | None) -> ReplanningPolicy:
        # several envs: each row of a batched step alone, as one env would run it
        return ReplanningPolicy(actor if job.num_envs == 1 else RowwiseActor(actor), replan_every)

    policy, config, fields, options = None, None, {"variant": job.label or "random"}, {}
    provenance: dict[str, Any] = {"checkpoint": "random", "replan_every": None, "max_steps": job.max_steps}
    if job.checkpoint is not None:
        from geoalign_rl.policy.checkpoint import load_policy

        actor = load_policy(job.checkpoint)
        actor.eval()
        actor.set_inference(initial_noise=job.initial_noise, ensemble_decay=job.ensemble_decay)
        policy = executed(actor, job.replan_every)
        config = actor.config
        label = getattr(actor, "label", config.variant)  # a composed policy names both parts
        fields = {"variant": job.label or label, "checkpoint": str(job.checkpoint.resolve()),
                  "initial_noise": config.initial_noise, "ensemble_decay": config.ensemble_decay}
        provenance.update(checkpoint=weights_digest(job.checkpoint), replan_every=policy.replan_every,
                          initial_noise=config.initial_noise, ensemble_decay=config.ensemble_decay)
        options = config.env_options()
    if job.finetuned is not None:
        from geoalign_rl.finetune.dsrl import load_finetuned_policy

        actor = load_finetuned_policy(job.finetuned)
        policy = executed(actor, job.replan_every or actor.execute_steps)
        config = actor.config
        fields = {"variant": job.label or f"{config.variant}+dsrl", "checkpoint": str(job.finetuned.resolve())}
        digests = [weights_digest(job.finetuned / part) for part in ("base_policy", "latent_policy")]
        provenance.update(checkpoint="+".join(digests), replan_every=policy.replan_every)
        options = config.env_options()
    provenance["variant"] = fields["variant"]
    if job.max_steps:
        options["max_episode_steps"] = job.max_steps
    return policy, config, fields, provenance, options


def _run(job: EvaluationJob) -> None:
    """Evaluates the job's share of every task's seeds into its log (only the episodes it lacks)."""
    import torch

    from geoalign_rl.evaluation import evaluate_to_log
    from geoalign_rl.reporting.episode_log import shard_of
    from geoalign_rl.tasks.make import frame_options

    policy, config, fields, provenance, options = _load(job)
    demo_seeds = _allowed_demo_seeds(job)
    # the steps whose frames the policy reads: its replans (every step with ensembling)
    render_every = policy.replan_every if job.skip_unread_frames and policy is not None else 1
    i, n = job.shard
    num_envs = min(job.num_envs, sum(shard_of(k, n) == i for k in range(job.episodes)))  # no idle sub-env
    log_path = job.log_path
    siblings = [p for p in sorted(job.out.glob(f"{job.log_name}*.jsonl")) if p != log_path]  # other shards' logs
    for task in job.tasks:
        with _task_env(task, num_envs, {**options, **frame_options(task, render_every)}) as env:
            if config is not None:
                config.check_env(env)
            with torch.inference_mode():
                evaluate_to_log(env, policy, log_path, task=task, num_episodes=job.episodes, seed=job.seed,
                                shard=job.shard, extra=fields, provenance={**provenance, **_env_provenance(task, options)},
                                sibling_logs=siblings,
                                demo_seeds=demo_seeds.get(task, ()))
        if job.record and job.shard[0] == 0:  # shard 0 records, so shards never write the same file
            _record(job, task, options, job.out / "recordings")


def _env_provenance(task: str, options: dict[str, Any]) -> dict[str, Any]:
    """The env settings, beside the policy's, that change a seed's episode: a log refuses to pool records
    made under others (a ManiSkill log from before ``reconfiguration_freq`` existed ran with 0)."""
    if not task.startswith("maniskill/"):
        return {}
    from geoalign_rl.envs.maniskill import ManiSkillConfig

    return {"reconfiguration_freq": options.get("reconfiguration_freq", ManiSkillConfig.reconfiguration_freq)}


@contextlib.contextmanager
def _task_env(task: str, num_envs: int, options: dict[str, Any]) -> Iterator[Any]:
    """One env of ``task`` in this process, or ``num_envs`` in ``ParallelEnv`` workers (module docstring),
    closed afterwards with this process's torch threads as they were.

    The policy's numerics depend on the thread count (the tiny policy runs another episode on 2
    threads than on 1), and TorchRL's ``ParallelEnv.close()`` raises it (to at most the count at
    ``import torchrl``): the next task would run another policy.
    """
    import torch

    from geoalign_rl.tasks import make_batched_env, make_env

    threads = torch.get_num_threads()
    if num_envs == 1:
        env = make_env(task, **options)
    else:
        env = make_batched_env(task, num_envs, num_threads=threads, shared_buffers=False, **options)
    try:
        yield env
    finally:
        env.close(raise_if_closed=False)  # a batched env whose workers failed to start is closed already
        torch.set_num_threads(threads)


def _record(job: EvaluationJob, task: str, options: dict[str, Any], folder: Path) -> None:
    """Re-runs the first ``job.record`` seeds of ``task`` with an intermediates-keeping actor, as recordings.

    Separate rollouts (not the evaluated ones): the collector keeps only the chunk, not the attention,
    and recording adds measured depth to the observation. The policy is deterministic, so with the same
    seed they are the evaluated episodes, unless the env's own randomness depends on the extra depth render.
    """
    import torch

    from geoalign_rl.diagnostics.recording import record_episode
    from geoalign_rl.tasks import make_env
    from geoalign_rl.policy.checkpoint import load_policy

    actor = load_policy(job.checkpoint, keep_intermediates=True)
    actor.eval()
    actor.set_inference(initial_noise=job.initial_noise, ensemble_decay=job.ensemble_decay)  # as evaluated
    env = make_env(task, depth=True, **options)
    try:
        for seed in range(job.seed, job.seed + min(job.record, job.episodes)):
            path = folder / f"{task.replace('/', '_')}_seed{seed}.rrd"
            with torch.inference_mode():
                rec = record_episode(env, actor, path, seed=seed, replan_every=job.replan_every)
            print(f"recording: {rec.path} ({rec.steps} steps, success={rec.success})")
    finally:
        env.close()


def write_report(out: str | os.PathLike, row_order: list[str] | None = None) -> str:
    """Merges every episode log in ``out``, writes ``results.md`` and ``overview.png``, returns the table."""
    from geoalign_rl.reporting.episode_log import merge_logs
    from geoalign_rl.reporting.success_table import bar_chart, markdown_table, summarize
    from geoalign_rl.tasks.libero import libero_table

    records = merge_logs(sorted(Path(out).glob("episodes*.jsonl")))
    summary = summarize(records)
    table = markdown_table(summary, row_order=row_order)
    text = f"# Evaluation\n\n{len(records)} episodes; success % [Wilson 95% interval].\n\n{table}\n"
    on_demo_seeds = sum(bool(r.get("demo_seed", False)) for r in records)
    if on_demo_seeds:  # geoalign eval --allow-demo-seeds: said under the table as well as in its cells
        note = (f"{on_demo_seeds} of the {len(records)} episodes ran on the policy's own demonstration seeds "
                "(--allow-demo-seeds): the cells that hold them are not held-out scores.")
        text += f"\n**{note}**\n"
        table += f"\n\n{note}"
    by_suite = libero_table(records)  # the paper's LIBERO layout, when LIBERO tasks were evaluated
    if by_suite:
        text += f"\n## LIBERO by suite\n\n{by_suite}\n"
        table += f"\n\nLIBERO by suite:\n{by_suite}"
    (Path(out) / "results.md").write_text(text)
    bar_chart(summary, Path(out) / "overview.png")
    return table + f"\n\nlog: {Path(out)}/episodes*.jsonl  table: {Path(out)}/results.md  chart: {Path(out)}/overview.png"
