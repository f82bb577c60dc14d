"""Success rate of the ALOHA geometry suite's scripted experts, in the end-effector sim and replayed.

For each task and seed: the expert plans its end-effector script from the episode's scene, runs it
in the mocap end-effector sim (``ee_mocap``), and its recorded joint positions are replayed in the
joint-space env (``joint_pos``, 20 Hz) the policy is trained on. The replayed episode's success (the
task's ``evaluate()``, episode ended by success or by the budget) is the number that counts; the
end-effector run's success is reported next to it. Rendering is reduced to one 8x8 camera (success
does not depend on images), so the timings are the physics and the expert, not the cameras.

Usage::

    python benchmarks/aloha_experts.py --episodes 50                 # all eight tasks
    python benchmarks/aloha_experts.py --task aloha/clear_tape --episodes 5
    python benchmarks/aloha_experts.py --episodes 50 --out benchmarks/aloha_experts.json

The results go in ``tasks/aloha/EXPERTS.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from geoalign_rl.rendering import configure_rendering

configure_rendering()

from geoalign_rl.atomic import atomic_write_text  # noqa: E402
from geoalign_rl.tasks.registry import BENCHMARK_SUITES  # noqa: E402

SUITE = tuple(BENCHMARK_SUITES["aloha_geometry"])  # the paper's eight tasks


def run_task(task_id: str, seeds: range) -> dict:
    """Runs the expert of ``task_id`` on ``seeds``; returns per-seed records and the totals."""
    from geoalign_rl import keys
    from geoalign_rl.tasks import make_env
    from geoalign_rl.tasks.aloha.experts import get_expert

    expert = get_expert(task_id)
    env = make_env(task_id, image_size=8, cameras=("cam_high",), camera_params=False)
    records = []
    try:
        for seed in seeds:
            start = time.perf_counter()
            actions, ee_info = expert.joint_trajectory(seed)
            env.set_seed(seed)
            td = env.reset()
            expert.reset()
            rollout = env.rollout(env.max_episode_steps, policy=expert, tensordict=td, auto_reset=False)
            success = bool(rollout["next", keys.SUCCESS].any())
            records.append(
                {
                    "seed": seed,
                    "ee_success": bool(ee_info["success"]),
                    "success": success,
                    "demo_steps": int(len(actions)),
                    "episode_steps": int(rollout.shape[0]),
                    "seconds": time.perf_counter() - start,
                    "final": {k: v for k, v in env.last_info.items() if isinstance(v, (bool, int, float))},
                }
            )
            print(f"{task_id} seed {seed}: ee {records[-1]['ee_success']} replayed {success}", flush=True)
    finally:
        expert.close()
        env.close()
    n = len(records)
    return {
        "task": task_id,
        "episodes": n,
        "ee_successes": sum(r["ee_success"] for r in records),
        "successes": sum(r["success"] for r in records),
        "median_seconds": sorted(r["seconds"] for r in records)[n // 2] if n else None,
        "median_episode_steps": sorted(r["episode_steps"] for r in records)[n // 2] if n else None,
        "failed_seeds": [r["seed"] for r in records if not r["success"]],
        "records": records,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", action="append", help="task id (repeatable); default: the eight suite tasks")
    parser.add_argument("--episodes", type=int, default=50, help="seeds per task (seed, seed + 1, ...)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)
    tasks = args.task or list(SUITE)
    results = [run_task(t, range(args.seed, args.seed + args.episodes)) for t in tasks]
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared); seeds {args.seed}..{args.seed + args.episodes - 1}")
    print("| Task | Replayed success | EE-sim success | Median steps | Median s / episode | Failed seeds |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| `{r['task']}` | {r['successes']}/{r['episodes']} | {r['ee_successes']}/{r['episodes']} | "
            f"{r['median_episode_steps']} | {r['median_seconds']:.1f} | {r['failed_seeds'] or '-'} |"
        )
    if args.out:
        atomic_write_text(args.out, json.dumps({"args": vars(args), "results": results}, indent=1))


if __name__ == "__main__":
    main()
