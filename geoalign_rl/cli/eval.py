"""``geoalign eval``: evaluate a policy checkpoint on tasks or a suite, resumable and shardable."""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import add_common, non_negative_int, positive_int

__all__ = ["register", "report"]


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
                   help="ACT temporal ensembling: query every step, older chunks weigh exp(k) more (default: the policy's)")
    p.add_argument("--initial-noise", choices=("gaussian", "zeros"),
                   help="where the flow sampler starts (default: the policy's; gaussian is the paper's)")
    p.add_argument("--label", help="name of this policy in the tables (default: its variant)")
    p.add_argument("--record", type=non_negative_int, default=0, metavar="N",
                   help="also write rerun recordings of the first N seeds of each task to OUT/recordings/ "
                   "(extra rollouts with the same seeds, measured depth on, run after the evaluation; needs --ckpt)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import contextlib

    import torch
    from geoalign_rl.config import ConfigError
    from geoalign_rl.envs import make_env
    from geoalign_rl.evaluation import evaluate_to_log
    from geoalign_rl.reporting.episode_log import parse_shard
    from geoalign_rl.run_lock import RunLockedError, run_lock
    from geoalign_rl.tasks.registry import suite_tasks

    if sum(map(bool, (args.ckpt, args.random, args.finetuned))) != 1:
        raise SystemExit("geoalign eval: give exactly one of --ckpt DIR, --finetuned RUN or --random")
    if bool(args.task) == bool(args.suite):
        raise SystemExit("geoalign eval: give --task (repeatable) or --suite, not both or neither")
    for flag, value, low in (("--workers", args.workers, 1), ("--replan-every", args.replan_every, 1),
                             ("--max-steps", args.max_steps, 1), ("--record", args.record, 0),
                             ("--slurm-timeout-min", args.slurm_timeout_min, 1)):
        if value is not None and value < low:
            raise ConfigError(f"{flag} {value} is invalid: expected an integer >= {low}")
    out = Path(args.out)
    shard = (0, 1) if args.workers > 1 else parse_shard(args.shard)

    # One writer per episode log: an unsharded run (or the driver of --workers N) holds OUT, a shard
    # its own log's lock, so a second `geoalign eval` writing the same log is refused while one runs.
    lock_dir = out if shard == (0, 1) else out / f".shard-{shard[0]}-of-{shard[1]}"
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(run_lock(lock_dir))
        except RunLockedError:
            holder = (lock_dir / ".lock").read_text().strip() or "unknown"
            raise RunLockedError(f"{out} is being evaluated by another geoalign eval (pid {holder}): wait for it to "
                                 "finish, or use another --out") from None
        if args.workers > 1:  # every shard runs this function with --shard i/n on the engine
            from geoalign_rl.distributed_evaluation import evaluate_sharded

            print(evaluate_sharded(args))
            return 0
        tasks = args.task or suite_tasks(args.suite)
        log_path = out / ("episodes.jsonl" if shard == (0, 1) else f"episodes.shard-{shard[0]}-of-{shard[1]}.jsonl")
        policy, extra, overrides = None, {"variant": args.label or "random"}, {}
        # What produced the records: the log refuses to pool another checkpoint or settings with them.
        provenance = {"checkpoint": "random", "replan_every": None, "max_steps": args.max_steps}
        if args.ckpt:
            from geoalign_rl.policy.checkpoint import load_policy, weights_digest
            from geoalign_rl.policy.replanning import ReplanningPolicy

            actor = load_policy(args.ckpt)
            actor.eval()
            actor.set_inference(initial_noise=args.initial_noise, ensemble_decay=args.ensemble_decay)
            policy = ReplanningPolicy(actor, args.replan_every)
            cfg = actor.config
            extra = {"variant": args.label or cfg.variant, "checkpoint": str(Path(args.ckpt).resolve()),
                     "initial_noise": cfg.initial_noise, "ensemble_decay": cfg.ensemble_decay}
            provenance.update(checkpoint=weights_digest(args.ckpt), replan_every=policy.replan_every,
                              initial_noise=cfg.initial_noise, ensemble_decay=cfg.ensemble_decay)
            overrides = {"cameras": tuple(cfg.camera_names), "image_size": tuple(cfg.image_size)}
            if cfg.oracle_state:
                overrides["oracle"] = True
        if args.finetuned:
            from geoalign_rl.finetune.dsrl import load_finetuned_policy
            from geoalign_rl.policy.checkpoint import weights_digest
            from geoalign_rl.policy.replanning import ReplanningPolicy

            actor = load_finetuned_policy(args.finetuned)
            policy = ReplanningPolicy(actor, args.replan_every or actor.execute_steps)
            cfg = actor.config
            extra = {"variant": args.label or f"{cfg.variant}+dsrl", "checkpoint": str(Path(args.finetuned).resolve())}
            digests = [weights_digest(Path(args.finetuned) / part) for part in ("base_policy", "latent_policy")]
            provenance.update(checkpoint="+".join(digests), replan_every=policy.replan_every)
            overrides = {"cameras": tuple(cfg.camera_names), "image_size": tuple(cfg.image_size)}
        provenance["variant"] = extra["variant"]
        if args.max_steps:
            overrides["max_episode_steps"] = args.max_steps
        if args.record and not args.ckpt:
            raise SystemExit("geoalign eval: --record needs --ckpt (a random policy has no intermediates to record)")
        siblings = [p for p in sorted(out.glob("episodes*.jsonl")) if p != log_path]  # other shards' logs
        for task in tasks:
            env = make_env(task, **overrides)
            try:
                if policy is not None:
                    actor.config.check_env(env)
                with torch.inference_mode():
                    evaluate_to_log(env, policy, log_path, task=task, num_episodes=args.episodes, seed=args.seed,
                                    shard=shard, extra=extra, provenance=provenance, sibling_logs=siblings)
            finally:
                env.close()
            if args.record and shard[0] == 0:  # shard 0 records, so shards never write the same file
                _record(args, task, overrides, out / "recordings")
        if not getattr(args, "shard_worker", False):  # a shard of --workers N: the driver reports once
            print(report(out))
    return 0


def _record(args: argparse.Namespace, task: str, overrides: dict, folder: Path) -> None:
    """Re-runs the first ``--record`` seeds of ``task`` with an intermediates-keeping actor, as recordings.

    Separate rollouts (not the evaluated ones): the collector keeps only the chunk, not the attention,
    and recording adds measured depth to the observation. The policy is deterministic, so with the same
    seed they are the evaluated episodes, unless the env's own randomness depends on the extra depth render.
    """
    import torch
    from geoalign_rl.diagnostics.recording import record_episode
    from geoalign_rl.envs import make_env
    from geoalign_rl.policy.checkpoint import load_policy

    actor = load_policy(args.ckpt, keep_intermediates=True)
    actor.eval()
    env = make_env(task, depth=True, **overrides)
    try:
        for seed in range(args.seed, args.seed + min(args.record, args.episodes)):
            path = folder / f"{task.replace('/', '_')}_seed{seed}.rrd"
            with torch.inference_mode():
                rec = record_episode(env, actor, path, seed=seed, replan_every=args.replan_every)
            print(f"recording: {rec.path} ({rec.steps} steps, success={rec.success})")
    finally:
        env.close()


def report(out: Path, row_order: list[str] | None = None) -> str:
    """Merges every episode log in ``out``, writes ``results.md`` and ``overview.png``, returns the table."""
    from geoalign_rl.reporting.episode_log import merge_logs
    from geoalign_rl.reporting.success_table import bar_chart, markdown_table, summarize

    records = merge_logs(sorted(Path(out).glob("episodes*.jsonl")))
    summary = summarize(records)
    table = markdown_table(summary, row_order=row_order)
    text = f"# Evaluation\n\n{len(records)} episodes; success % [Wilson 95% interval].\n\n{table}\n"
    from geoalign_rl.tasks.libero import libero_table

    by_suite = libero_table(records)  # the paper's LIBERO layout, when LIBERO tasks were evaluated
    if by_suite:
        text += f"\n## LIBERO by suite\n\n{by_suite}\n"
        table += f"\n\nLIBERO by suite:\n{by_suite}"
    (Path(out) / "results.md").write_text(text)
    bar_chart(summary, Path(out) / "overview.png")
    return table + f"\n\nlog: {Path(out)}/episodes*.jsonl  table: {Path(out)}/results.md  chart: {Path(out)}/overview.png"
