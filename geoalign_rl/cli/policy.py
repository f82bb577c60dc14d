"""``geoalign policy``: inspect the GeoAlign policy of a preset or a checkpoint.

Subcommands::

    geoalign policy info [--preset cpu|paper] [--variant geoalign] [--ckpt DIR]   # parameter counts per stage
    geoalign policy export RUN --out DIR   # the policy of a training run's last checkpoint (also mid-run)
    geoalign policy reliance DIR --demos STORE   # does an image policy read its images or copy its state?
    geoalign policy compose --reader DIR --controller DIR --out DIR   # perception, then control, as one policy

The policy is built on the meta device, so ``--preset paper`` (about 1.2 B parameters) allocates
no memory.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoalign_rl.cli.common import add_common

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    group = sub.add_parser(
        "policy",
        help="the GeoAlign policy: parameter counts of a preset, variant or checkpoint",
        description="Inspect the GeoAlign actor (GEP branch, state-query aligner, semantic encoder, flow-matching DiT head).",
    )
    group.set_defaults(func=None, _parser=group)
    psub = group.add_subparsers(dest="policy_command", metavar="ACTION")
    p = psub.add_parser("info", help="build the actor on the meta device and print its parameter counts per stage")
    add_common(p, "preset", "variant", "ckpt", ckpt={"help": "checkpoint directory (its config replaces --preset)"},
               variant={"default": None, "help": "policy variant (default: geoalign, or the checkpoint's)"})
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_info)
    p = psub.add_parser("export", help="write the policy of a training run's last resumable checkpoint (the moving "
                        "average when kept), e.g. to evaluate a run before it ends")
    p.add_argument("run", type=Path, help="a `geoalign train --out` run directory")
    add_common(p, "out", out={"required": True, "help": "policy checkpoint directory to write"})
    p.set_defaults(func=_export)
    p = psub.add_parser("reliance", help="open loop on held-out demonstrations: does an image policy's chunk follow "
                        "its images or its joint state (geoalign_rl.diagnostics.state_reliance)")
    p.add_argument("policy", type=Path, help="policy checkpoint directory (geoalign train's policy/)")
    p.add_argument("--demos", type=Path, required=True, help="the demonstration store it was trained on")
    p.add_argument("--held-out", type=int, default=10, metavar="K",
                   help="pair the last K successful demonstrations of each task, the ones `geoalign train "
                        "--val-episodes K` held out (default 10)")
    p.add_argument("--times", type=int, nargs="+", default=None, metavar="T",
                   help="episode steps to compare at (default 0 10 20 40 80)")
    p.set_defaults(func=_reliance)
    p = psub.add_parser("compose", help="one policy from a pixel policy's object-pose readout and a state-only oracle "
                        "controller (perception, then control); geoalign eval and demos rollouts run it as any policy")
    p.add_argument("--reader", type=Path, required=True,
                   help="policy checkpoint with an object-pose readout (trained with --object-pose-readout)")
    p.add_argument("--controller", type=Path, required=True,
                   help="state-only oracle policy of the same task (trained on demos collected with --oracle); "
                   "composing the same pair into the same --out again keeps it")
    p.add_argument("--task", default=None, help="the task both were trained on, whose bodies seen modulo a turn (a cube) "
                   "get their yaw made consistent (default: the reader's demonstrations' task)")
    add_common(p, "out", out={"required": True, "help": "new directory for the composed policy (both parts copied)"})
    p.set_defaults(func=_compose)


def _info(args: argparse.Namespace) -> int:
    import torch

    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.checkpoint import read_config
    from geoalign_rl.policy.config import GeoAlignConfig

    if args.ckpt is not None:
        config = read_config(args.ckpt)
    else:
        config = GeoAlignConfig.from_preset(args.preset, semantic={"instruction_backend": "hashing"})
    with torch.device("meta"):
        actor = make_policy(config, variant=args.variant)
    counts = actor.parameter_counts()
    if args.json:
        print(json.dumps({"preset": args.preset, "variant": actor.config.variant, "parameters": counts}))
        return 0
    print(f"GeoAlign policy, variant {actor.config.variant}, {len(config.camera_names)} cameras at "
          f"{config.image_size}, d_v={config.d_v}, {config.head.depth}-block DiT")
    for name, n in counts.items():
        print(f"  {name:12s} {n:>15,d}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from geoalign_rl.training.behavior_cloning import export_run_policy

    if Path(args.out).resolve() == (Path(args.run) / "policy").resolve():
        raise SystemExit(f"geoalign policy export: --out {args.out} is the run's own policy/ folder: choose another")
    try:
        out, step = export_run_policy(args.run, args.out)
    except FileNotFoundError as err:
        raise SystemExit(f"geoalign policy export: {err}") from None
    print(f"wrote the policy of {args.run} at step {step} to {out}")
    return 0


def _compose(args: argparse.Namespace) -> int:
    from geoalign_rl.config import ConfigError
    from geoalign_rl.policy.checkpoint import save_composed

    try:
        symmetric = _symmetric_yaw(args.reader, args.task)
        out = save_composed(args.reader, args.controller, args.out, symmetric_yaw=symmetric)
    except (ValueError, FileNotFoundError, FileExistsError, ConfigError) as err:
        raise SystemExit(f"geoalign policy compose: {err}") from None
    yaws = "" if not symmetric else f"; yaws seen modulo a turn: {symmetric['orders']}"
    print(f"the composed policy (reader {args.reader}, controller {args.controller}) is in {out}{yaws}")
    return 0


def _symmetric_yaw(reader: Path, task: str | None) -> dict | None:
    """``{"layout", "orders"}`` of the reader's task's bodies seen modulo a turn, from its oracle env
    (ALOHA tasks declare them; ``None`` when the task has none or is not an ALOHA task)."""
    from geoalign_rl.config import ConfigError
    from geoalign_rl.policy.checkpoint import read_config, read_demo_seeds

    if task is None:
        tasks = sorted(read_demo_seeds(reader) or {})
        if len(tasks) != 1:
            raise ConfigError(f"the reader {reader} records the demonstrations of {tasks or 'no task'}: expected one "
                              "task; name it with --task")
        task = tasks[0]
    if not task.startswith("aloha/"):
        return None
    from geoalign_rl.tasks import make_env

    config = read_config(reader)
    env = make_env(task, oracle=True, cameras=(), depth=False)
    try:
        layout, orders = tuple(env.state_layout[config.state_dim:]), dict(env.oracle_yaw_symmetry)
    finally:
        env.close()
    if len(layout) != config.object_pose_dim:
        raise ConfigError(f"{task}'s oracle env serves {len(layout)} pose entries: expected the reader's "
                          f"object_pose_dim {config.object_pose_dim} (is --task the reader's task?)")
    return {"layout": list(layout), "orders": orders} if orders else None


def _reliance(args: argparse.Namespace) -> int:
    from collections import Counter

    from geoalign_rl.config import ConfigError
    from geoalign_rl.demos.store import DemoStore, DemoStoreError
    from geoalign_rl.diagnostics.state_reliance import DEFAULT_TIMES, format_reliance, state_reliance
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import split_episodes

    def fail(message: str) -> SystemExit:
        return SystemExit(f"geoalign policy reliance: {message}")

    if args.held_out < 2:
        raise fail(f"--held-out {args.held_out} is invalid: expected at least 2 episodes")
    try:
        store = DemoStore(args.demos)
    except (FileNotFoundError, DemoStoreError) as err:
        raise fail(f"--demos {args.demos}: {err}") from None
    successes = Counter(e.task for e in store.episodes if e.success)
    for task, n in sorted(successes.items()):
        if n <= args.held_out:
            raise fail(f"--held-out {args.held_out} is invalid: task {task!r} has only {n} successful "
                       "demonstrations (the training kept at least one)")
    try:
        actor = load_policy(args.policy, single="geoalign policy reliance")
    except FileNotFoundError as err:
        raise fail(f"no policy checkpoint at {args.policy}: {err}") from None
    except ConfigError as err:
        raise fail(str(err)) from None
    _, held_out = split_episodes(store, args.held_out)
    try:
        rows = state_reliance(actor, store, held_out, args.times or DEFAULT_TIMES)
    except KeyError as err:  # the store lacks one of the policy's cameras
        raise fail(f"the policy does not match --demos {args.demos}: {err.args[0]}") from None
    except ValueError as err:
        raise fail(str(err)) from None
    print(f"{args.policy} on {len(held_out)} held-out demonstrations of {args.demos} (pairs i, i+1 of a task; "
          "to_images / to_state: the prediction from images of i with the state of i+1, against each one's chunk)")
    print(format_reliance(rows))
    return 0
