"""``geoalign policy``: inspect the GeoAlign policy of a preset or a checkpoint.

Subcommands::

    geoalign policy info [--preset cpu|paper] [--variant geoalign] [--ckpt DIR]   # parameter counts per stage
    geoalign policy export RUN --out DIR   # the policy of a training run's last checkpoint (also mid-run)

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
