"""Success by the object's yaw modulo 90 degrees: where a square block makes the expert's grasp bimodal.

The ALOHA experts pinch a box across two faces with the gripper yaw nearest the arm's heading
(``tasks/aloha/experts.face_yaw``). For a square block that choice jumps by 90 degrees where the
block's yaw modulo 90 crosses +-45: two nearly equal scenes get wrist turns 90 degrees apart, a
bimodal target that a deterministic sampler (``--initial-noise zeros``) or ACT ensembling can average
into neither grasp. This benchmark reads evaluation logs (``geoalign eval --out DIR``), rebuilds each
episode's start from its seed (no policy runs), and prints the success rate per bin of
``|yaw mod 90|`` (0: faces square to the gripper, 45: the jump), with Wilson 95% intervals.

    .venv/bin/python benchmarks/yaw_breakdown.py RUN/eval_a RUN/eval_b --task aloha/plate_top --body block
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def yaw_mod_90(yaw_rad: float) -> float:
    """``yaw`` folded into [-45, 45) degrees (a square's symmetry).

    >>> yaw_mod_90(math.radians(100.0)), yaw_mod_90(math.radians(-44.0))
    (10.0, -44.0)
    """
    return round((math.degrees(yaw_rad) + 45.0) % 90.0 - 45.0, 6)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="+", type=Path, help="evaluation directories (their episodes*.jsonl are pooled)")
    p.add_argument("--task", required=True, help="the task the logs evaluated, e.g. aloha/plate_top")
    p.add_argument("--body", default="block", help="the task object whose yaw is binned (default: block)")
    p.add_argument("--bins", type=float, nargs="+", default=[0.0, 15.0, 30.0, 45.0],
                   help="edges of |yaw mod 90| in degrees (default: 0 15 30 45)")
    args = p.parse_args(argv)
    edges = sorted(args.bins)
    if len(edges) < 2 or edges[0] < 0 or edges[-1] > 45:
        p.error(f"--bins {args.bins} is invalid: expected at least two edges in [0, 45]")

    from geoalign_rl.reporting.wilson import wilson_interval
    from geoalign_rl.tasks import make_env

    records = []
    for log in args.logs:
        files = sorted(log.glob("episodes*.jsonl"))
        if not files:
            p.error(f"{log} has no episodes*.jsonl: expected a `geoalign eval --out` directory")
        for f in files:
            records += [r for r in map(json.loads, f.read_text().splitlines()) if r.get("task") == args.task]
    if not records:
        p.error(f"the logs hold no episode of {args.task!r}")
    env = make_env(args.task, image_size=16, cameras=("cam_high",))
    yaw = {}
    try:
        names = [env.physics.model.body(i).name for i in range(env.physics.model.nbody)]
        if args.body not in names:
            p.error(f"--body {args.body!r} is not a body of {args.task}: expected one of its objects")
        for seed in sorted({int(r["seed"]) for r in records}):
            env.set_seed(seed)
            env.reset()
            w, x, y, z = env.physics.body_quat(args.body)  # heading about the table's z axis
            yaw[seed] = abs(yaw_mod_90(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
    finally:
        env.close()
    print(f"{args.task}: {len(records)} episodes ({len(yaw)} seeds) from {len(args.logs)} logs")
    print("| abs(yaw mod 90) (deg) | episodes | successes | success [Wilson 95%] |")
    print("| --- | ---: | ---: | --- |")
    for lo, hi in zip(edges, edges[1:]):
        last = hi == edges[-1]
        rows = [r for r in records if lo <= yaw[int(r["seed"])] < hi or (last and yaw[int(r["seed"])] == hi)]
        n, k = len(rows), sum(bool(r["success"]) for r in rows)
        if n:
            a, b = wilson_interval(k, n)
            print(f"| {lo:g}-{hi:g} | {n} | {k} | {100 * k / n:.1f}% [{100 * a:.1f}, {100 * b:.1f}] |")
        else:
            print(f"| {lo:g}-{hi:g} | 0 | 0 | - |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
