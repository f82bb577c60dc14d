"""``geoalign demo``: the main job on its embedded default, end to end, in one command.

The default (about 15 minutes on a 2-core CPU machine; the stages print their own times):

1. ``geoalign doctor``: the render paths this needs work here.
2. The policy: an image policy this project trained with its own commands and ships with its sha256
   (:mod:`geoalign_rl.pretrained`; two cameras at 112x112, no privileged state), checked and loaded.
   ``--from-scratch`` runs the commands that made it instead (its demonstrations, its training and the
   refinement stages its entry declares, if any; about 3 hours here for the default) and uses the policy they train.
3. ``geoalign geometry render`` + ``train`` + ``eval`` + ``figures depth``: a small robot-domain RGB-D set
   rendered from the ALOHA scenes, a short SiLog post-training of the DA-V2-Small branch from random
   weights (no official file here), the held-out depth metrics before and after, and a depth panel
   of the evaluation task's first held-out frame. Always trained here.
4. ``geoalign eval``: the policy in a TorchRL collector on held-out seeds (1000, 1001, ...: no
   demonstration, tuning step or checkpoint choice used them; two envs in worker processes, the
   records of one env), as a success table with Wilson 95% intervals and a bar chart, and a rerun
   recording of the first episode.
5. The control check (the learning ladder's first rung, ``benchmarks/LADDER.md``): a state-only
   policy on the oracle observation (the cube's pose in the state, no image) of
   ``aloha/transfer_cube``, trained here with the same flow-matching head, loss and trainer, evaluated
   in the same collector on held-out seeds (``--skip-control`` skips it).

Every stage is resumable: rerunning the command skips what is finished (demonstrations, the GEP run,
the policy run, evaluated episodes). The stages are the ordinary subcommands (:func:`plan` lists
them), so a longer run is the same commands with bigger numbers.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

from geoalign_rl.cli.common import add_common, positive_int

__all__ = ["register", "plan", "Stage", "EVAL_SEED", "CONTROL_TASK"]

CONTROL_TASK = "aloha/transfer_cube"  # the control check's task (the ladder's rung 1)
EVAL_SEED = 1000  # the first held-out evaluation seed: demonstrations use seeds from 0 (a few hundred at most)


@dataclass(frozen=True)
class Stage:
    """One stage of the demo: a ``geoalign`` subcommand, or ``argv=None`` for the shipped-policy check."""

    name: str
    argv: tuple[str, ...] | None
    trained: bool = False  # trains something on this machine (for the summary)
    skip_if_exists: str | None = None  # a file whose presence means the stage is done (stages that do not resume)


def register(sub: argparse._SubParsersAction) -> None:
    from geoalign_rl.pretrained import DEFAULT_POLICY, SHIPPED_POLICIES

    p = sub.add_parser(
        "demo",
        help="run the end-to-end demonstration on its embedded default (resumable)",
        description="Load (or, with --from-scratch, train) an image policy, post-train the GEP branch, evaluate the "
        "policy on held-out seeds with a rerun recording, and run the state-only control check.",
    )
    add_common(p, "out", "seed", "episodes", "num", out={"default": Path("outputs/demo")},
               seed={"help": "first demonstration seed of --from-scratch and of the control check (default: 0)"},
               episodes={"default": 20, "help": f"evaluation episodes, seeds {EVAL_SEED}, {EVAL_SEED + 1}, ... "
                         "(default: 20)"},
               num={"help": "with --from-scratch: demonstrations to collect (default: the shipped policy's)"})
    p.add_argument("--policy", default=DEFAULT_POLICY, choices=sorted(SHIPPED_POLICIES),
                   help="the shipped policy to load, or whose commands --from-scratch runs (default: %(default)s)")
    p.add_argument("--from-scratch", action="store_true",
                   help="train the policy here with the commands that made the shipped one (about 3 hours on 2 cores for the default)")
    p.add_argument("--steps", type=positive_int,
                   help="with --from-scratch: steps of the policy training (default: the shipped policy's; its "
                   "refinement stages keep theirs)")
    p.add_argument("--gep-epochs", type=positive_int, default=1, help="GEP post-training epochs (default: 1)")
    p.add_argument("--skip-doctor", action="store_true", help="do not run the doctor first")
    p.add_argument("--skip-control", action="store_true",
                   help="skip the control check (a state-only oracle policy on aloha/transfer_cube)")
    p.add_argument("--control-steps", type=positive_int, default=4000,
                   help="training steps of the control check's policy (default: 4000)")
    p.set_defaults(func=run)


def _with(argv: tuple[str, ...], flag: str, value) -> tuple[str, ...]:
    """``argv`` with the value after ``flag`` replaced (``value=None`` keeps it)."""
    if value is None:
        return argv
    i = argv.index(flag)
    return (*argv[: i + 1], str(value), *argv[i + 2 :])


# What a shipped entry's placeholders stand for where its commands are printed, not run.
_READABLE = {"demos": "DEMOS", "run": "RUN", "work": "WORK"}


def _folders(args: argparse.Namespace) -> dict[str, Path]:
    """The folders a ``--from-scratch`` run writes under ``--out``, by their placeholder's name."""
    out = Path(args.out)
    return {"demos": out / "demos", "run": out / "policy_run", "work": out / "refine"}


def _subcommand(argv: tuple[str, ...]) -> str | None:
    """The geoalign subcommand of ``argv`` (its first word that names one: global flags come first)."""
    from geoalign_rl.cli import SUBCOMMANDS

    return next((arg for arg in argv if arg in SUBCOMMANDS), None)


def policy_dir(args: argparse.Namespace) -> Path:
    """Where the evaluated policy checkpoint is: trained under ``--out`` or shipped in the package."""
    from geoalign_rl.pretrained import SHIPPED_POLICIES

    if args.from_scratch:
        return SHIPPED_POLICIES[args.policy].final_policy_dir(**_folders(args))
    return SHIPPED_POLICIES[args.policy].path


def _made_by(entry) -> list[str]:
    """The commands that made shipped policy ``entry``, in order, with its folders as DEMOS, RUN, WORK."""
    return [f"geoalign {' '.join(entry.collect_argv)} --out {_READABLE['demos']}",
            f"geoalign {' '.join(entry.train_argv)} --demos {_READABLE['demos']} --out {_READABLE['run']}",
            *(f"geoalign {' '.join(argv)}" for _, argv in entry.refine(**_READABLE))]


def plan(args: argparse.Namespace) -> list[Stage]:
    """The demo's stages for parsed ``args``, in order (nothing runs).

    >>> from geoalign_rl.cli import build_parser
    >>> [s.name for s in plan(build_parser().parse_args(["demo", "--skip-control"]))]
    ['doctor', 'policy: shipped weights', 'render RGB-D', 'GEP post-training', 'depth metrics', 'depth panel', 'evaluation']
    """
    from geoalign_rl.pretrained import SHIPPED_POLICIES

    out, entry = Path(args.out), SHIPPED_POLICIES[args.policy]
    stages = []
    if not args.skip_doctor:
        stages.append(Stage("doctor", ("doctor", "--only", "torch", "torchrl", "tensordict", "mujoco_egl",
                                       "mujoco_osmesa")))
    policy = policy_dir(args)
    if args.from_scratch:
        folders = _folders(args)
        collect = _with(_with(entry.collect_argv, "--num", args.num), "--seed", args.seed)
        stages.append(Stage("demonstrations", (*collect, "--out", str(folders["demos"]))))
        train = _with(entry.train_argv, "--steps", args.steps)
        stages.append(Stage("policy training", (*train, "--demos", str(folders["demos"]), "--out",
                                                str(folders["run"])), trained=True))
        stages += [Stage(name, argv, trained=_subcommand(argv) == "train") for name, argv in entry.refine(**folders)]
    else:
        stages.append(Stage("policy: shipped weights", None))
    rgbd, gep_run = out / "rgbd", out / "gep"
    stages += [
        Stage("render RGB-D", ("geometry", "render", "--out", str(rgbd), "--source", "mujoco", "--episodes", "16",
                               "--frames-per-episode", "6", "--size", "112", "112", "--seed", str(args.seed)),
              skip_if_exists=str(rgbd / "meta.json")),
        Stage("GEP post-training", ("geometry", "train", "--data", str(rgbd), "--out", str(gep_run),
                                    "--epochs", str(args.gep_epochs)), trained=True),
        Stage("depth metrics", ("geometry", "eval", "--data", str(rgbd), "--ckpt", str(gep_run), "--split", "test",
                                "--json", str(out / "depth_metrics.json"))),
        Stage("depth panel", ("figures", "depth", "--gep", str(gep_run / "post_trained.pth"), "--task", entry.task,
                              "--seed", str(EVAL_SEED), "--out", str(out / "depth_panel.png"))),
        Stage("evaluation", ("--threads", "1", "eval", "--ckpt", str(policy), "--task", entry.task,
                             "--episodes", str(args.episodes), "--seed", str(EVAL_SEED), "--record", "1", "--num-envs", "2",
                             *entry.eval_argv, "--out", str(out / "eval"))),
    ]
    if not args.skip_control:
        control = out / "control"
        stages += [
            Stage("control: oracle demonstrations", (
                "demos", "collect", "--task", CONTROL_TASK, "--num", "100", "--seed", str(args.seed), "--no-images",
                "--oracle", "--out", str(control / "demos"))),
            Stage("control: state-only policy", (
                "--threads", "1", "train", "--demos", str(control / "demos"), "--out", str(control / "policy_run"),
                "--variant", "rgb_only", "--steps", str(args.control_steps), "--absolute-actions", "--ema-decay",
                "0.999", "--initial-noise", "zeros"), trained=True),
            Stage("control: evaluation", (
                "--threads", "1", "eval", "--ckpt", str(control / "policy_run" / "policy"), "--task", CONTROL_TASK,
                "--episodes", "20", "--seed", str(EVAL_SEED), "--ensemble-decay", "0.01", "--out",
                str(control / "eval"))),  # ACT's temporal ensembling, rung 1's execution (LADDER.md); one env
            # (a camera-less env serves no empty image entry since 2026-12-24, so --num-envs 2 would work too)
        ]
    names = [s.name for s in stages]
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:  # a refinement stage named like one of the demo's own
        raise ValueError(f"shipped policy {args.policy!r}: refine stage name(s) {twice} are stage names of the demo "
                         "already: expected names of their own")
    return stages


def _success_line(eval_dir: Path) -> str:
    """``k/n = p% [lo, hi]`` of an evaluation folder's episode logs."""
    from geoalign_rl.reporting.episode_log import merge_logs
    from geoalign_rl.reporting.success_table import Cell

    records = merge_logs(sorted(eval_dir.glob("episodes*.jsonl")))
    cell = Cell(sum(bool(r["success"]) for r in records), len(records))
    return f"{cell.successes}/{cell.trials} = {cell}"


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.cli import main
    from geoalign_rl.pretrained import SHIPPED_POLICIES, ShippedWeightsError, shipped_policy_dir

    if args.num is not None and not args.from_scratch or args.steps is not None and not args.from_scratch:
        raise SystemExit("geoalign demo: --num and --steps change the --from-scratch training: add --from-scratch")
    out, entry = Path(args.out), SHIPPED_POLICIES[args.policy]
    timings: dict[str, float] = {}
    for stage in plan(args):
        print(f"\n=== {stage.name}" + (f": geoalign {' '.join(stage.argv)}" if stage.argv else ""), flush=True)
        t0 = time.perf_counter()
        if stage.argv is None:
            try:
                path = shipped_policy_dir(args.policy)
            except ShippedWeightsError as err:
                raise SystemExit(f"geoalign demo: {err}") from None
            lines = [f"loaded {path} (sha256 checked): {entry.variant} policy of {entry.task}",
                     "  made by: " + "\n           ".join(_made_by(entry))]
            if entry.refine_argv:  # the shipped checkpoint is not the first training's
                lines.append(f"  policy:   {entry.final_policy_dir(**_READABLE).as_posix()}")
            print("\n".join([*lines, f"  measured: {entry.result}"]))
        elif stage.skip_if_exists and Path(stage.skip_if_exists).exists():
            print(f"done already ({stage.skip_if_exists} exists)")
        else:
            code = main(list(stage.argv))
            if code:
                raise SystemExit(f"demo stage {stage.name!r} failed with exit code {code}")
        timings[stage.name] = time.perf_counter() - t0
    print("\n=== done")
    for name, seconds in timings.items():
        print(f"  {name:32s} {seconds / 60:6.1f} min")
    trained = [s.name for s in plan(args) if s.trained]
    loaded = [] if args.from_scratch else [f"the {entry.variant} policy ({policy_dir(args)}, sha256 checked)"]
    control = "" if args.skip_control else (
        f"\n  control/eval/                     the control check, a state-only oracle policy on {CONTROL_TASK}: "
        f"{_success_line(out / 'control' / 'eval')}")
    recordings = sorted((out / "eval" / "recordings").glob("*.rrd"))
    recording = f"{recordings[0]} (rerun FILE.rrd)" if recordings else "none written"
    print(f"""
policy success on {entry.task}, held-out seeds {EVAL_SEED}-{EVAL_SEED + args.episodes - 1}: {_success_line(out / 'eval')}
trained here: {', '.join(trained)}
loaded: {', '.join(loaded) or 'nothing (--from-scratch)'}

outputs in {out}/:
  eval/results.md                   success with Wilson 95% intervals
  eval/overview.png                 the success chart
  eval/recordings/                  the rerun recording of the first episode: {recording}
  depth_panel.png                   RGB | measured depth | the post-trained GEP's depth, first held-out frame
  depth_metrics.json                held-out depth metrics before / after post-training / constant
  gep/                              the GEP post-training run (post_trained.pth, before.pth){control}

The GEP post-training here is one short epoch from random weights (no official DA-V2 file on this
machine) and the shipped policy is {entry.variant}, so the geometry branch does not drive the policy
yet (benchmarks/GEP.md, benchmarks/LADDER.md).""")
    return 0
