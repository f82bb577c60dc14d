"""``geoalign train``: behaviour cloning of a policy on a demonstration store (resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import add_common

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a GeoAlign policy (any variant) on demonstrations; rerun to resume",
        description="Behaviour cloning with the flow-matching loss. The run directory holds resumable "
        "checkpoints, metrics (scalars/*.csv), loss.png and, at the end, the policy checkpoint policy/.",
    )
    p.add_argument("--demos", type=Path, required=True, help="demonstration store (geoalign demos collect)")
    add_common(p, "out", "preset", "variant", "seed", out={"required": True, "help": "run directory"},
               seed={"default": None, "help": "training seed (default: the preset's, 42)"})
    p.add_argument("--steps", type=int, help="optimizer steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, help="batch size (default: the preset's)")
    p.add_argument("--gep-checkpoint", type=str, help="post-trained GEP weights (geoalign geometry train)")
    p.add_argument("--gep-base-checkpoint", type=str, help="GEP weights before post-training (no_post_training)")
    p.add_argument("--feature-cache", type=Path, help="GEP feature cache of the same store (geoalign geometry cache)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.training.behavior_cloning import train_policy
    from geoalign_rl.training.config import TrainConfig

    overrides = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size), ("seed", args.seed)) if v is not None}
    train_config = TrainConfig.from_preset(args.preset, **overrides)
    policy_overrides = {k: v for k, v in (("gep_checkpoint", args.gep_checkpoint),
                                          ("gep_base_checkpoint", args.gep_base_checkpoint)) if v}
    policy_dir = train_policy(args.demos, args.out, preset=args.preset, variant=args.variant,
                              train_config=train_config, feature_cache=args.feature_cache, **policy_overrides)
    print(f"policy checkpoint: {policy_dir}")
    print(f"loss curve: {Path(args.out) / 'loss.png'}")
    return 0
