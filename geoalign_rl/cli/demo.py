"""``geoalign demo``: the main job on its embedded default, end to end, in one command.

The default (under 30 minutes on a 2-core CPU machine):

1. ``geoalign doctor``: the render paths this needs work here.
2. ``geoalign demos collect``: scripted-expert demonstrations of one ALOHA geometry task
   (``aloha/transparent_bottle`` by default), two cameras at 112x112, with depth.
3. ``geoalign geometry render`` + ``train`` + ``eval``: a small robot-domain RGB-D set rendered from
   the ALOHA scenes, a short SiLog post-training of the DA-V2-Small branch, and the held-out depth
   metrics before and after.
4. ``geoalign train``: a small GeoAlign policy (``cpu`` preset) on the post-trained GEP features.
5. ``geoalign eval``: the policy in a TorchRL collector on fixed seeds, as a success table.
6. The control check (the learning ladder's first rung, ``benchmarks/LADDER.md``): a state-only
   policy on the oracle observation (the cube's pose in the state, no image) of
   ``aloha/transfer_cube``, trained with the same flow-matching head, loss and trainer, evaluated in
   the same collector on held-out seeds. It shows the training loop solves a task on this machine;
   the GeoAlign pixel run above is smoke-scale and is not expected to (``--skip-control`` skips it).

Every stage is resumable: rerunning the command skips what is finished (demonstrations, the GEP run,
the policy run, evaluated episodes). The stages are the ordinary subcommands, so a longer run is the
same commands with bigger numbers (printed at the end).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from geoalign_rl.cli.common import add_common, positive_int

__all__ = ["register"]

CONTROL_TASK = "aloha/transfer_cube"  # the control check's task (the ladder's rung 1)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the end-to-end demonstration on its embedded default (resumable)",
        description="Collect demonstrations, post-train the GEP branch, train a GeoAlign policy, evaluate it.",
    )
    add_common(p, "task", "out", "seed", "episodes", "num",
               task={"default": "aloha/transparent_bottle"}, out={"default": Path("outputs/demo")},
               episodes={"default": 10, "help": "evaluation episodes (default: 10)"},
               num={"default": 12, "help": "demonstrations to collect (default: 12)"})
    p.add_argument("--steps", type=positive_int, default=400, help="policy training steps (default: 400)")
    p.add_argument("--gep-epochs", type=positive_int, default=1, help="GEP post-training epochs (default: 1)")
    p.add_argument("--skip-doctor", action="store_true", help="do not run the doctor first")
    p.add_argument("--skip-control", action="store_true",
                   help="skip the control check (a state-only oracle policy on aloha/transfer_cube)")
    p.add_argument("--control-steps", type=positive_int, default=4000,
                   help="training steps of the control check's policy (default: 4000)")
    p.set_defaults(func=run)


def _stage(title: str) -> float:
    print(f"\n=== {title}", flush=True)
    return time.perf_counter()


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.cli import main

    out = Path(args.out)
    cameras = ["cam_high", "cam_right_wrist"]
    timings: dict[str, float] = {}

    def step(name: str, argv: list[str]) -> None:
        t0 = _stage(f"{name}: geoalign {' '.join(argv)}")
        code = main(argv)
        timings[name] = time.perf_counter() - t0
        if code:
            raise SystemExit(f"demo stage {name!r} failed with exit code {code}")

    if not args.skip_doctor:
        step("doctor", ["doctor", "--only", "torch", "torchrl", "tensordict", "mujoco_egl", "mujoco_osmesa"])
    demos = out / "demos"
    step("demonstrations", ["demos", "collect", "--task", args.task, "--num", str(args.num), "--out", str(demos),
                            "--seed", str(args.seed), "--cameras", *cameras, "--image-size", "112"])
    rgbd, gep_run = out / "rgbd", out / "gep"
    if not (rgbd / "meta.json").exists():
        step("render RGB-D", ["geometry", "render", "--out", str(rgbd), "--source", "mujoco", "--episodes", "16",
                              "--frames-per-episode", "6", "--size", "112", "112", "--seed", str(args.seed)])
    step("GEP post-training", ["geometry", "train", "--data", str(rgbd), "--out", str(gep_run),
                               "--epochs", str(args.gep_epochs)])
    step("depth metrics", ["geometry", "eval", "--data", str(rgbd), "--ckpt", str(gep_run),
                           "--json", str(out / "depth_metrics.json")])
    policy_run = out / "policy_run"
    step("policy training", ["train", "--demos", str(demos), "--out", str(policy_run), "--steps", str(args.steps),
                             "--gep-checkpoint", str(gep_run / "post_trained.pth"),
                             "--gep-base-checkpoint", str(gep_run / "before.pth")])
    step("evaluation", ["eval", "--ckpt", str(policy_run / "policy"), "--task", args.task,
                        "--episodes", str(args.episodes), "--seed", "1000", "--out", str(out / "eval")])
    if not args.skip_control:
        control = out / "control"
        step("control: oracle demonstrations", [
            "demos", "collect", "--task", CONTROL_TASK, "--num", "100", "--seed", str(args.seed), "--no-images",
            "--oracle", "--out", str(control / "demos")])
        step("control: state-only policy", [
            "--threads", "1", "train", "--demos", str(control / "demos"), "--out", str(control / "policy_run"),
            "--variant", "rgb_only", "--steps", str(args.control_steps), "--absolute-actions", "--ema-decay", "0.999",
            "--initial-noise", "zeros"])
        step("control: evaluation", [
            "--threads", "1", "eval", "--ckpt", str(control / "policy_run" / "policy"), "--task", CONTROL_TASK,
            "--episodes", "20", "--seed", "1000", "--out", str(control / "eval")])
    print("\n=== done")
    for name, seconds in timings.items():
        print(f"  {name:20s} {seconds / 60:6.1f} min")
    print(f"""
outputs in {out}/:
  demos/              the demonstration store (geoalign demos info {demos})
  gep/                GEP post-training run (post_trained.pth, before.pth); depth_metrics.json
  policy_run/loss.png the policy's loss curve; policy_run/policy/ its checkpoint
  eval/results.md     success with Wilson 95% intervals; eval/overview.png the bar chart
  control/eval/       the control check: a state-only oracle policy on {CONTROL_TASK} (benchmarks/LADDER.md)

This default is a smoke-scale run: {args.num} demonstrations, {args.steps} training steps and a
one-epoch GEP post-training from random weights (no official DA-V2 file here), so expect a low
success rate. The same commands at the cpu presets (geoalign train --preset cpu: 6,000 steps;
geometry train --preset cpu: 6 epochs; 40 demonstrations) are what benchmarks/RESULTS.md reports.""")
    return 0
