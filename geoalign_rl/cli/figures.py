"""``geoalign figures``: the diagnostic figures as PNGs.

Subcommands::

    geoalign figures depth     --ckpt POLICY --task TASK [--seed S] [--steps T] --out depth.png
    geoalign figures depth     --gep GEP.pth --task TASK [--seed S] [--size S] --out depth.png
    geoalign figures attention --ckpt POLICY --task TASK [--seed S] [--steps T] [--head J] --out attention.png
    geoalign figures success   EVAL_DIR [EVAL_DIR ...] --out success.png
    geoalign figures curves    RUN_DIR [RUN_DIR ...] [--scalars loss lr] --out curves.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import add_common, non_negative_int, positive_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    group = sub.add_parser(
        "figures",
        help="diagnostic figures: depth panel, attention panel, success chart, training curves",
        description="Matplotlib PNGs of a policy's diagnostics (the paper's depth and attention figures) and of "
        "evaluation and training outputs.",
    )
    group.set_defaults(func=None, _parser=group)
    gsub = group.add_subparsers(dest="figures_command", metavar="FIGURE")
    for name, help_text in (("depth", "RGB | measured depth | predicted depth per view, same crop and scale"),
                            ("attention", "every state query's attention over every view at one rollout step")):
        p = gsub.add_parser(name, help=help_text, description=help_text + " (deterministic policy, step --steps "
                            "of the episode reset with --seed).")
        add_common(p, "ckpt", "task", "seed", "out", ckpt={"required": name == "attention",
                                                            "help": "policy checkpoint directory"},
                   task={"required": True}, out={"required": True, "help": "PNG to write"})
        p.add_argument("--steps", type=non_negative_int, default=0,
                       help="policy steps taken before the figure's step (default 0)")
        if name == "attention":
            p.add_argument("--head", type=non_negative_int, help="one attention head (default: the mean over heads)")
        else:
            p.add_argument("--gep", type=Path, help="a DA-V2 weight file instead of --ckpt (geoalign geometry train's "
                           "post_trained.pth): its depth of the reset frame of --task, on the task's default cameras")
            p.add_argument("--size", type=positive_int, default=112,
                           help="with --gep: the model's input crop, a multiple of 14 (default 112)")
        p.set_defaults(func=_policy_figure, figure=name)

    p = gsub.add_parser("success", help="success bar chart across variants and tasks from evaluation folders")
    p.add_argument("eval_dirs", nargs="+", type=Path, help="`geoalign eval --out` / ablation folders with episodes*.jsonl")
    add_common(p, "out", out={"required": True, "help": "PNG to write"})
    p.add_argument("--title", default="Success rate", help="figure title")
    p.set_defaults(func=_success)

    p = gsub.add_parser("curves", help="training curves from run directories' scalars/*.csv")
    p.add_argument("run_dirs", nargs="+", type=Path, help="`geoalign train --out` run directories")
    add_common(p, "out", out={"required": True, "help": "PNG to write"})
    p.add_argument("--scalars", nargs="+", default=["loss"], help="scalar names (scalars/<name>.csv), default: loss")
    p.set_defaults(func=_curves)


def _policy_figure(args: argparse.Namespace) -> int:
    from geoalign_rl.diagnostics.figures import attention_panel, depth_panel, rollout_inputs
    from geoalign_rl.config import ConfigError
    from geoalign_rl.policy.checkpoint import load_policy

    if args.figure == "depth" and (args.ckpt is None) == (args.gep is None):
        raise SystemExit("geoalign figures depth: give exactly one of --ckpt (a policy) and --gep (a DA-V2 file)")
    if args.figure == "depth" and args.gep is not None:
        from geoalign_rl.diagnostics.figures import gep_depth_inputs

        try:
            x = gep_depth_inputs(args.gep, args.task, seed=args.seed, size=args.size)
        except ValueError as err:
            raise SystemExit(f"geoalign figures depth: {err}") from None
        path = depth_panel(x["rgb"], x["measured"], x["predicted"], args.out, size=x["size"],
                           max_depth=x["max_depth"], camera_names=x["camera_names"])
        print(f"wrote {path}")
        return 0
    try:
        actor = load_policy(args.ckpt, single=f"geoalign figures {args.figure}", keep_intermediates=True)
    except ConfigError as err:
        raise SystemExit(f"geoalign figures {args.figure}: {err}") from None
    actor.eval()
    x = rollout_inputs(actor, args.task, seed=args.seed, steps=args.steps)
    if args.figure == "depth":
        path = depth_panel(x["rgb"], x["measured"], x["predicted"], args.out, size=x["size"],
                           max_depth=x["max_depth"], camera_names=x["camera_names"])
    else:
        path = attention_panel(x["rgb"], x["attention"], args.out, size=x["size"], head=args.head,
                               camera_names=x["camera_names"])
    print(f"wrote {path}")
    return 0


def _success(args: argparse.Namespace) -> int:
    from geoalign_rl.diagnostics.figures import success_chart

    print(f"wrote {success_chart(args.eval_dirs, args.out, title=args.title)}")
    return 0


def _curves(args: argparse.Namespace) -> int:
    from geoalign_rl.diagnostics.figures import training_curves

    print(f"wrote {training_curves(args.run_dirs, args.out, scalars=args.scalars)}")
    return 0
