"""An object-pose readout in closed loop: its error on the rollouts' frames, and what a perfect one buys.

Runs a policy trained with ``--object-pose-readout`` on an env that also serves the true poses
(``oracle=True``; the policy is given only its joint state), once per ``--pose`` source:
``predicted`` (as deployed) and ``privileged`` (the head reads the true pose instead of its readout).
Prints per source the success rate with its Wilson 95% interval and the readout's position error per
range of env steps (:mod:`geoalign_rl.diagnostics.readout_closed_loop`); ``--out DIR`` keeps one JSON
file per source (the episode records and every readout error, per task object). Use validation seeds
(the ladder's 2000+) for choices, the held-out test seeds (1000+; rung 3: 3000+) only to report. A composed
policy (`geoalign policy compose`, rung 3) runs as deployed with ``predicted``; with ``privileged`` its
controller reads the env's true poses through the composition's symmetric yaw: the ceiling of a perfect
readout.

    .venv/bin/python benchmarks/readout_closed_loop.py runs/ladder/rung2p/train_pose_12k/policy \
        --task aloha/transfer_cube --episodes 20 --seed 2000 --ensemble-decay 0.01 --initial-noise zeros \
        --pose predicted privileged --out runs/ladder/rung2p/readout_loop
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from geoalign_rl.policy.config import INITIAL_NOISE


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", help="policy directory of a run trained with --object-pose-readout, or a composed policy "
                   "(geoalign policy compose: with --pose privileged its controller reads the true poses, through the "
                   "composition's symmetric yaw)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=2000, help="first seed (validation seeds: keep them apart from the test seeds)")
    p.add_argument("--pose", nargs="+", default=None, choices=("predicted", "privileged"),
                   help="default: both (with --controller: predicted)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's budget")
    p.add_argument("--ensemble-decay", type=float, default=None, help="ACT temporal ensembling (default: the policy's)")
    p.add_argument("--replan-every", type=int, default=None, help="default: the policy's")
    p.add_argument("--initial-noise", choices=INITIAL_NOISE, default=None, help="default: the policy's")
    p.add_argument("--controller", help="an oracle-state policy directory (rung 1): it acts on the joint state and "
                   "the readout's predicted poses (perception, then control); only with --pose predicted")
    p.add_argument("--out", type=Path, help="write <source>.json here (records and readout errors)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid: expected at least 1")
    if args.pose is None:
        args.pose = ["predicted"] if args.controller else ["predicted", "privileged"]
    if args.controller and args.pose != ["predicted"]:
        p.error(f"--pose {' '.join(args.pose)} is invalid with --controller: expected --pose predicted (the controller fed "
                "the true poses: a composed checkpoint, `geoalign policy compose`, with --pose privileged)")

    import torch

    from geoalign_rl.diagnostics.readout_closed_loop import closed_loop_readout, format_closed_loop
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.reporting.wilson import wilson_interval

    torch.set_num_threads(args.threads)
    actor = load_policy(args.ckpt)
    actor.eval()
    actor.set_inference(initial_noise=args.initial_noise)
    controller = None
    if args.controller:
        controller = load_policy(args.controller, single="--controller")
        controller.eval()
        controller.set_inference(initial_noise=args.initial_noise)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    for source in args.pose:
        t0 = time.perf_counter()
        records, rows = closed_loop_readout(actor, args.task, episodes=args.episodes, seed=args.seed, pose_source=source,
                                            ensemble_decay=args.ensemble_decay, replan_every=args.replan_every,
                                            controller=controller,
                                            **({"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}))
        wall = time.perf_counter() - t0
        k, n = sum(r.success for r in records), len(records)
        lo, hi = wilson_interval(k, n)
        print(f"\n## pose source: {source}: {k}/{n} = {100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] "
              f"(seeds {args.seed}-{args.seed + n - 1}, {wall:.0f} s)\n")
        bodies = sorted({b for r in rows for b in r.by_body})
        for body in bodies or [None]:  # one table per task object (the plate tasks: the plate and the block)
            print(f"\n{body or 'the first object'}:\n")
            print(format_closed_loop(records, rows, body=body))
        if args.out:
            payload = {"source": source, "ckpt": str(args.ckpt), "controller": args.controller, "task": args.task, "seed": args.seed, "wall_s": wall,
                       "records": [dataclasses.asdict(r) for r in records],
                       "readout": [dataclasses.asdict(r) for r in rows]}
            path = args.out / f"{source}{'_controller' if controller is not None else ''}.json"
            tmp = path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(payload))
            tmp.replace(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
