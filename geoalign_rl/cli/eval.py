"""``geoalign eval``: evaluate a policy checkpoint on tasks or a suite, resumable and shardable."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from geoalign_rl.cli.common import INITIAL_NOISE_CHOICES, add_common, non_negative_int, positive_int

if TYPE_CHECKING:
    from geoalign_rl.evaluation_job import EvaluationJob

__all__ = ["register", "build_job"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a policy checkpoint (or a random policy) on tasks or a suite",
        description="Runs N episodes per task through a TorchRL collector with fixed seeds (seed .. seed+N-1, "
        "shared across variants), appends one record per episode to OUT/episodes*.jsonl as it goes (a rerun "
        "resumes; nothing is counted twice), then writes OUT/results.md (success with Wilson 95%% intervals) "
        "and OUT/overview.png.",
    )
    add_common(p, "ckpt", "task", "episodes", "seed", "out", out={"required": True, "help": "evaluation directory"},
               task={"action": "append", "help": "task id (repeatable)"}, episodes={"default": 20})
    p.add_argument("--suite", help="a suite instead of --task: aloha_geometry, aloha, maniskill, libero_spatial, "
                   "libero_object, libero_goal, libero_10, libero_all (the paper's 40 LIBERO tasks), libero_90")
    p.add_argument("--random", action="store_true", help="evaluate a uniformly random policy (no --ckpt)")
    p.add_argument("--finetuned", type=Path, metavar="RUN",
                   help="evaluate a `geoalign finetune` run instead of --ckpt: its base policy driven by the learned "
                   "noise policy (deterministic mean), chunks executed as in training unless --replan-every")
    p.add_argument("--shard", default="0/1", help="run shard i of n (i/n); shards' logs merge in OUT")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="run N shards at once on --engine (default 1: this process only); the report is merged once")
    p.add_argument("--engine", choices=("ray", "slurm"), default="ray",
                   help="with --workers: Ray tasks (local, or the cluster at --ray-address / RAY_ADDRESS) or a "
                   "Slurm job array through submitit (logs in OUT/slurm)")
    p.add_argument("--ray-address", help="a running Ray cluster (e.g. auto); default: a local Ray instance")
    p.add_argument("--slurm-partition", help="Slurm partition of the job array")
    p.add_argument("--slurm-timeout-min", type=positive_int, help="Slurm time limit per shard job, in minutes")
    p.add_argument("--replan-every", type=positive_int, help="actions executed per predicted chunk (default: the policy's)")
    p.add_argument("--max-steps", type=positive_int, help="cap on steps per episode (default: the task's budget)")
    p.add_argument("--ensemble-decay", type=float,
                   help="ACT temporal ensembling: query every step, older chunks weigh exp(k) more per step (ACT: 0.01; "
                        "k < 0 weighs the newer ones more; default: the policy's)")
    p.add_argument("--initial-noise", choices=INITIAL_NOISE_CHOICES,
                   help="where the flow sampler starts (default: the policy's): gaussian, the paper's, a fresh draw per "
                   "chunk; zeros, the flow's origin; episode, one draw per episode seed for all its chunks")
    p.add_argument("--label", help="name of this policy in the tables (default: its variant)")
    p.add_argument("--num-envs", type=positive_int, default=1, metavar="N",
                   help="run N episodes at once, in env worker processes, the policy queried once per step for all "
                   "of them, row by row (default 1: one env in this process); the records are those of one env, "
                   "seed for seed")
    p.add_argument("--skip-unread-frames", action="store_true",
                   help="render the cameras only at the steps the policy reads them (its replans; ALOHA tasks): "
                   "the same records, less rendering")
    p.add_argument("--record", type=non_negative_int, default=0, metavar="N",
                   help="also write rerun recordings of the first N seeds of each task to OUT/recordings/ "
                   "(extra rollouts with the same seeds, measured depth on, run after the evaluation; needs --ckpt)")
    p.add_argument("--allow-demo-seeds", action="store_true",
                   help="score seeds the policy's demonstrations were collected on (refused by default: such a "
                   "score is not held out; e.g. to compare with the training seeds); their records are marked demo_seed and "
                   "the results table marks their cells as not held out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.config import ConfigError
    from geoalign_rl.evaluation_job import check_held_out, run_evaluation

    for flag, value in (("--workers", args.workers), ("--slurm-timeout-min", args.slurm_timeout_min)):
        if value is not None and value < 1:
            raise ConfigError(f"{flag} {value} is invalid: expected an integer >= 1")
    job = build_job(args)
    check_held_out(job)  # before any worker starts
    if args.workers > 1:  # every shard runs the job with its shard on the engine; the report is merged once
        from geoalign_rl.distributed_evaluation import evaluate_sharded

        slurm = {k: v for k, v in (("slurm_partition", args.slurm_partition),
                                   ("timeout_min", args.slurm_timeout_min)) if v}
        print(evaluate_sharded(job, args.workers, engine=args.engine, address=args.ray_address,
                               slurm_parameters=slurm))
    else:
        print(run_evaluation(job))
    return 0


def build_job(args: argparse.Namespace) -> EvaluationJob:
    """The :class:`~geoalign_rl.evaluation_job.EvaluationJob` of parsed ``geoalign eval`` flags."""
    from geoalign_rl.evaluation_job import EvaluationJob
    from geoalign_rl.reporting.episode_log import parse_shard
    from geoalign_rl.tasks.registry import suite_tasks

    if sum(map(bool, (args.ckpt, args.random, args.finetuned))) != 1:
        raise SystemExit("geoalign eval: give exactly one of --ckpt DIR, --finetuned RUN or --random")
    if bool(args.task) == bool(args.suite):
        raise SystemExit("geoalign eval: give --task (repeatable) or --suite, not both or neither")
    if args.record and not args.ckpt:
        raise SystemExit("geoalign eval: --record needs --ckpt (a random policy has no intermediates to record)")
    if args.workers > 1 and args.shard != "0/1":
        raise SystemExit(f"geoalign eval: --workers {args.workers} shards the run itself: drop --shard {args.shard}")
    return EvaluationJob(
        out=args.out, tasks=tuple(args.task or suite_tasks(args.suite)), checkpoint=args.ckpt or None,
        finetuned=args.finetuned or None, label=args.label, episodes=args.episodes, seed=args.seed,
        shard=parse_shard(args.shard), replan_every=args.replan_every, max_steps=args.max_steps,
        ensemble_decay=args.ensemble_decay, initial_noise=args.initial_noise, num_envs=args.num_envs,
        skip_unread_frames=args.skip_unread_frames, record=args.record, allow_demo_seeds=args.allow_demo_seeds)
