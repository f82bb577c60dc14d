"""Cost of a rerun recording vs a plain evaluation episode (same env, policy, seed and steps).

usage: .venv/bin/python benchmarks/recording_overhead.py [--steps 20] [--size 56] [--repeats 3]
Prints the median wall time of each, interleaved, and the size of one recording.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import geoalign_rl  # noqa: F401  (render settings first)
import torch

from geoalign_rl.diagnostics.recording import record_episode
from geoalign_rl.tasks import make_env
from geoalign_rl.evaluation import evaluate
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.replanning import ReplanningPolicy


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--size", type=int, default=56)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.manual_seed(0)
    cams = ("cam_high", "cam_right_wrist")
    cfg = tiny_config(camera_names=cams, state_dim=14, action_dim=14, image_size=(args.size, args.size),
                      gep={"image_size": args.size}, semantic={"image_size": args.size, "patch_size": 8 if args.size % 16 else 16}, processor={"relative_action_dims": ()})
    actor = make_policy(cfg, keep_intermediates=True).eval()
    plain = ReplanningPolicy(make_policy(cfg).eval())
    plain.actor.load_state_dict(actor.state_dict())
    env = make_env("aloha/plate_top", cameras=cams, image_size=args.size, depth=True, max_episode_steps=args.steps)
    times: dict[str, list[float]] = {"evaluate (collector)": [], "record_episode (.rrd)": []}
    out = Path(tempfile.mkdtemp())
    try:
        for _ in range(args.repeats):
            t = time.perf_counter()
            with torch.inference_mode():
                evaluate(env, plain, num_episodes=1, seed=0)
            times["evaluate (collector)"].append(time.perf_counter() - t)
            t = time.perf_counter()
            with torch.inference_mode():
                rec = record_episode(env, actor, out / "ep.rrd", seed=0)
            times["record_episode (.rrd)"].append(time.perf_counter() - t)
    finally:
        env.close()
    print(f"aloha/plate_top, 2 cameras at {args.size}x{args.size} with depth, tiny policy (GEP input {args.size}), "
          f"{args.steps} steps, median of {args.repeats}, torch threads {torch.get_num_threads()}")
    for name, ts in times.items():
        print(f"| {name} | {statistics.median(ts):.2f} s | {1000 * statistics.median(ts) / args.steps:.0f} ms/step |")
    print(f"recording: {rec.steps} steps, {rec.replans} chunks, {(out / 'ep.rrd').stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
