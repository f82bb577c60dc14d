"""``geoalign ablate``: the controlled ablation of the six variants on one suite (resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import add_common, positive_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ablate",
        help="train and evaluate the six variants with one protocol; writes OUT/RESULTS.md (resumable)",
        description="Demonstrations (the paper's data regime), GEP post-training, one training run per variant "
        "(same data, seeds, steps, batch, augmentation; last checkpoint), evaluation on shared seeds, and the "
        "paper's ablation and runtime tables. Rerun the same command to resume.",
    )
    add_common(p, "out", "preset", "episodes", "seed", out={"required": True, "help": "ablation directory"},
               episodes={"default": None, "help": "evaluation episodes per task (default: the preset's, 20)"},
               seed={"default": None, "help": "first evaluation seed (default: 1000)"})
    p.add_argument("--suite", default="aloha_geometry", help="task suite (default: aloha_geometry)")
    p.add_argument("--tasks", nargs="+", help="a subset of the suite's tasks")
    p.add_argument("--variants", nargs="+", help="a subset of the variants (default: all six)")
    p.add_argument("--steps", type=positive_int, help="training steps per variant (default: the training preset's)")
    p.add_argument("--num-demos", type=positive_int, help="demonstrations per task instead of the paper's regime")
    p.add_argument("--gep-init", help="official depth_anything_v2_vits.pth to post-train from (default: random init)")
    p.add_argument("--max-steps", type=positive_int, help="cap on steps per evaluation episode")
    p.add_argument("--no-feature-cache", action="store_true", help="run the frozen GEP encoder at every training step")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.ablation import AblationConfig, run_ablation

    over = {"suite": args.suite, "tasks": args.tasks, "variants": args.variants, "steps": args.steps,
            "num_demos": args.num_demos, "gep_init": args.gep_init, "max_steps": args.max_steps,
            "episodes": args.episodes, "eval_seed": args.seed}
    over = {k: v for k, v in over.items() if v is not None}
    if args.no_feature_cache:
        over["use_feature_cache"] = False
    path = run_ablation(AblationConfig.from_preset(args.preset, **over), args.out)
    print(Path(path).read_text())
    print(f"results: {path}")
    return 0
