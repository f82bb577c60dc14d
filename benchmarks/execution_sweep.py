"""How a trained policy's chunks are executed, side by side on the same seeds: replan interval x initial
noise x temporal ensembling (the learning ladder's "what was tried" table, benchmarks/LADDER.md).

Every setting runs the same episodes (seeds ``--seed .. --seed + --episodes - 1``) through
:func:`geoalign_rl.evaluation.evaluate` (the TorchRL collector ``geoalign eval`` uses); a row per
setting: successes, Wilson 95% interval, wall time. Pick settings on *validation* seeds (the ladder
uses 2000+) and report on held-out ones (1000+) that no choice saw.

    .venv/bin/python benchmarks/execution_sweep.py runs/ladder/tc/policy --task aloha/transfer_cube \
        --episodes 30 --seed 2000 --replan 8 4 2 --noise zeros gaussian --ensemble 0.01 --out sweep.jsonl
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

from geoalign_rl.policy.config import INITIAL_NOISE


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", help="policy directory (geoalign train's OUT/policy)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=2000, help="first seed (validation seeds: keep them apart from the test seeds)")
    p.add_argument("--replan", type=int, nargs="+", default=[None], help="replan intervals (default: the policy's)")
    p.add_argument("--noise", nargs="+", default=[None], choices=INITIAL_NOISE, help="initial noise modes")
    p.add_argument("--ensemble", type=float, nargs="*", default=[],
                   help="also run ACT temporal ensembling with these decays (replans every step)")
    p.add_argument("--out", type=Path, help="append one JSON line per setting here")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    import torch

    from geoalign_rl.tasks import make_env
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.reporting.wilson import wilson_interval

    torch.set_num_threads(args.threads)
    actor = load_policy(args.ckpt)
    actor.eval()
    cfg = actor.config
    settings = [(r, n, None) for r, n in itertools.product(args.replan, args.noise)]
    settings += [(1, n, k) for k, n in itertools.product(args.ensemble, args.noise)]
    print(f"| replan every | initial noise | ensemble decay | success ({args.episodes} episodes, seeds {args.seed}+) | wall s |")
    print("| ---: | --- | ---: | --- | ---: |")
    env = make_env(args.task, **cfg.env_options())  # its cameras, zoom and oracle state
    cfg.check_env(env)
    try:
        for replan, noise, decay in settings:
            actor.set_inference(initial_noise=noise)
            policy = ReplanningPolicy(actor, replan, ensemble_decay=decay)  # None: the policy's own setting
            t0 = time.perf_counter()
            with torch.inference_mode():
                records = evaluate(env, policy, num_episodes=args.episodes, seed=args.seed, task=args.task)
            wall = time.perf_counter() - t0
            k = sum(r.success for r in records)
            lo, hi = wilson_interval(k, len(records))
            row = dict(ckpt=str(args.ckpt), task=args.task, episodes=len(records), seed=args.seed,
                       replan_every=policy.replan_every, initial_noise=actor.config.initial_noise,
                       ensemble_decay=decay, successes=k, low=lo, high=hi, wall_s=round(wall, 1))
            print(f"| {policy.replan_every} | {actor.config.initial_noise} | {decay if decay is not None else '-'} | "
                  f"{k}/{len(records)} = {100 * k / len(records):.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] | {wall:.0f} |",
                  flush=True)
            if args.out:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
