"""Success rate of the ManiSkill suite's experts over N seeds, per stage, as a Markdown table.

For each task: ManiSkill's motion planner (numpy-1 subprocess, ``pd_joint_pos``) on seeds
``0..N-1``, then ManiSkill's control-mode conversion of the successful plans to the policy's
control mode (``pd_ee_delta_pose``; ManiSkill keeps only conversions that still solve the task).
Optionally (``--replay K``) the first K converted demos are replayed in the project's env
(``make_env``, panda_wristcam; base camera only, at 64 x 64, + depth) and stored, which is what
``geoalign demos collect`` does for every demo.

    python benchmarks/expert_success.py --seeds 50 --out benchmarks/expert_success.md
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

from geoalign_rl.rendering import configure_rendering

configure_rendering()

from geoalign_rl.atomic import atomic_write_text  # noqa: E402
from geoalign_rl.demos.maniskill_import import import_maniskill, read_trajectory_index  # noqa: E402
from geoalign_rl.tasks.maniskill.experts import MotionPlanningExpert, convert_control_mode  # noqa: E402
from geoalign_rl.tasks.maniskill.standard import STANDARD_SUITE  # noqa: E402
from geoalign_rl.tasks.registry import get_task  # noqa: E402


def run_task(env_id: str, seeds: int, replay: int, work: Path) -> dict:
    spec = get_task(f"maniskill/{env_id}")
    t0 = time.perf_counter()
    run = MotionPlanningExpert(env_id).run(range(seeds), work / env_id, "plans")
    plan_s = time.perf_counter() - t0
    planned = sum(a.success for a in run.attempts)
    converted, conv_s = 0, 0.0
    replayed, replay_s = None, 0.0
    if run.traj_path is not None:
        t0 = time.perf_counter()
        conv = convert_control_mode(run.traj_path, spec.control_mode)
        conv_s = time.perf_counter() - t0
        converted = len(read_trajectory_index(conv)["episodes"])
        if replay:
            t0 = time.perf_counter()
            index = read_trajectory_index(conv)
            keep = index["episodes"][:replay]
            # replay a prefix: a trimmed copy of the index next to the converted file
            sub = conv.with_name("replay_subset.h5")
            import h5py

            with h5py.File(conv) as src, h5py.File(sub, "w") as dst:
                for e in keep:
                    src.copy(f"traj_{e['episode_id']}", dst)
            sub.with_suffix(".json").write_text(json.dumps({**index, "episodes": keep}))
            # one small camera: this checks that the actions solve the task in make_env's env
            # (panda_wristcam), rendering cost is set by the camera count (NOTES.md)
            report = import_maniskill(sub, work / env_id / "store", source="motionplanning",
                                      cameras=("base_camera",), image_size=64)
            replayed = (len(report.committed), len(keep))
            replay_s = time.perf_counter() - t0
    failures = {}
    for a in run.attempts:
        if not a.success:
            failures[a.reason.split(":")[0]] = failures.get(a.reason.split(":")[0], 0) + 1
    return {
        "env_id": env_id,
        "seeds": seeds,
        "planned": planned,
        "converted": converted,
        "replayed": replayed,
        "plan_s": plan_s,
        "conv_s": conv_s,
        "replay_s": replay_s,
        "control_mode": spec.control_mode,
        "failures": failures,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--tasks", nargs="*", default=list(STANDARD_SUITE))
    p.add_argument("--replay", type=int, default=0, help="replay and store the first K converted demos per task")
    p.add_argument("--out", type=Path, default=Path("benchmarks/expert_success.md"))
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.tasks:
            row = run_task(env_id, args.seeds, args.replay, Path(tmp))
            print(json.dumps(row), flush=True)
            rows.append(row)
            write_table(rows, args)  # after every task, so a cut-short run still reports
    return 0


def write_table(rows: list[dict], args: argparse.Namespace) -> None:
    lines = [
        "# Expert success rates: ManiSkill standard suite",
        "",
        f"Command: `python benchmarks/expert_success.py --seeds {args.seeds} --replay {args.replay}`  ",
        f"Machine: {platform.machine()}, {platform.system()}, Python {sys.version.split()[0]}, CPU sim "
        "(physx_cpu), shared 2-core CPU; times are wall-clock under load.  ",
        "Planner: ManiSkill 3.0.1 motion-planning solutions (mplib 0.1.1, numpy 1.26 subprocess), seeds "
        f"0..{args.seeds - 1}. Conversion: ManiSkill `replay_trajectory -c` to the task's control mode.",
        "",
        "| Task | Planner success | After conversion | Expert success rate | Replayed in make_env | Failure reasons | Plan s/seed | Convert s/demo |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        replayed = f"{r['replayed'][0]}/{r['replayed'][1]}" if r["replayed"] else "not run"
        fails = ", ".join(f"{k} x{v}" for k, v in r["failures"].items()) or "-"
        lines.append(
            f"| {r['env_id']} | {r['planned']}/{r['seeds']} | {r['converted']}/{r['seeds']} ({r['control_mode']}) | "
            f"{r['converted'] / r['seeds']:.0%} | {replayed} | {fails} | {r['plan_s'] / r['seeds']:.2f} | "
            f"{r['conv_s'] / max(r['planned'], 1):.2f} |"
        )
    atomic_write_text(args.out, "\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
