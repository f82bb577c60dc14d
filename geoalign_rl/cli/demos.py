"""``geoalign demos``: collect, import, inspect and validate demonstration stores.

* ``geoalign demos collect --task ID --num N --out DIR --seed S``: run the task's expert until the
  store at DIR holds N successful demonstrations (resumes an interrupted collection).
* ``geoalign demos import FILE.h5 --out DIR``: replay a ManiSkill trajectory file in the task's
  env to render every camera and depth, and store the successful episodes;
  ``geoalign demos import --format libero FILES_demo.hdf5 --out DIR`` reads LIBERO demo files.
* ``geoalign demos rollouts POLICY --task ID --seed S --episodes N --out DIR``: record a readout
  policy's own closed-loop episodes on the oracle env (true poses beside the images), solved or not,
  for ``geoalign train --pose-demos DIR`` (DAgger for the readout); rerunning resumes.
* ``geoalign demos info DIR``: episodes and how many succeeded, lengths, expert attempts,
  state/action statistics (``--json`` for the raw summary).
* ``geoalign demos validate DIR``: report corrupt or inconsistent episodes by name (exit code 1).
* ``geoalign demos stats DIR --out FILE``: write normalization statistics (mean/std/min/max).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from geoalign_rl.cli.common import INITIAL_NOISE_CHOICES, add_common, positive_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demos",
        help="collect, import, inspect and validate demonstration stores",
        description="Demonstration stores: memory-mapped frames with per-episode metadata (geoalign_rl/demos/README.md).",
    )
    p.set_defaults(func=None, _parser=p)
    actions = p.add_subparsers(dest="demos_command", metavar="ACTION")

    c = actions.add_parser("collect", help="collect demonstrations with the task's expert (resumable)",
                           description="Runs the task's expert on seeds S, S+1, ... until DIR holds N successful "
                           "demonstrations; seeds already tried are skipped, so rerunning resumes.")
    add_common(c, "task", "num", "out", "seed", "preset", task={"required": True}, out={"required": True},
               num={"help": "successful demonstrations wanted (default: the preset's: 5 for cpu, the paper's data regime for paper)"})
    c.add_argument("--max-attempts", type=positive_int, help="stop after this many seeds tried in all (default 3 * num + 10)")
    c.add_argument("--action-noise", type=float, default=0.0, metavar="STD",
                   help="ALOHA: DART noise injection, the std (rad) of correlated noise added to the executed arm-joint "
                        "targets; the frames keep the expert's action (default 0: none)")
    c.add_argument("--noise-correlation", type=float, default=0.9, metavar="RHO",
                   help="step-to-step correlation of that noise, in [0, 1) (default 0.9)")
    c.add_argument("--start-noise", type=float, default=0.0, metavar="STD",
                   help="ALOHA: perturbed starts, the std (rad) of Gaussian noise on each arm's joints at reset; the "
                        "expert plans from there and the seed places the objects as without it (default 0)")
    _add_env_flags(c)
    c.add_argument("--oracle-tcp", action="store_true",
                   help="ALOHA, with --oracle: also each arm's TCP position (forward kinematics of its joints)")
    c.add_argument("--camera-zoom", nargs="+", metavar="CAM=FACTOR",
                   help="aloha/ tasks: render these cameras with a field of view narrowed by FACTOR (cam_high=2: the "
                        "central half of its view, as a 2x render center-cropped); a policy trained on the store is "
                        "evaluated with the same zoom")
    c.set_defaults(func=run_collect)

    i = actions.add_parser("import", help="import ManiSkill trajectories or LIBERO demo files into a store",
                           description="ManiSkill (--format maniskill, default): replays each episode of a trajectory "
                           "file in the task's env (rendering every camera and depth) and stores the ones that end in "
                           "success. LIBERO (--format libero): reads the demos of LIBERO *_demo.hdf5 files (robomimic "
                           "layout) without a simulator: images turned right side up and resized, the env's 8-D state.")
    i.add_argument("traj", type=Path, nargs="+", help="ManiSkill trajectory .h5 (its .json next to it), or LIBERO *_demo.hdf5 files")
    i.add_argument("--format", choices=("maniskill", "libero"), default="maniskill", help="file format (default maniskill)")
    i.add_argument("--image-flip", choices=("vertical", "rotate180"), default="vertical",
                   help="LIBERO: turn images as the env will (vertical: right side up; rotate180: OpenVLA's)")
    add_common(i, "out", "task", out={"required": True},
               task={"help": "task id (default: maniskill/<env_id of the file>, or <suite>/<name> of a LIBERO file name)"})
    i.add_argument("--keep-failed", action="store_true", help="also store episodes that do not end in success")
    _add_env_flags(i)
    i.set_defaults(func=run_import)

    r = actions.add_parser("rollouts", help="record a readout policy's own rollouts on the oracle env (DAgger states)",
                           description="Runs a policy trained with --object-pose-readout as deployed (its joint state "
                           "only) on the task's oracle env, one episode per seed, and stores every episode, solved or "
                           "not, with the true poses in the state: the frames geoalign train --pose-demos trains the "
                           "readout on. Seeds already in DIR are skipped, so rerunning resumes. Keep the seeds apart "
                           "from the demonstrations', the validation and the test seeds.")
    r.add_argument("policy", type=Path, help="policy directory (a run's policy/) with an object-pose readout")
    add_common(r, "task", "out", "seed", task={"required": True}, out={"required": True},
               seed={"required": True, "help": "first rollout seed (apart from the demonstration, validation and test seeds)"})
    r.add_argument("--episodes", type=positive_int, required=True, help="rollouts to record (seeds S .. S+N-1)")
    r.add_argument("--pose", choices=("predicted", "privileged"), default="predicted",
                   help="what the head reads: its readout's prediction, as deployed (default), or the true pose")
    r.add_argument("--ensemble-decay", type=float, help="ACT temporal ensembling (default: the policy's)")
    r.add_argument("--replan-every", type=positive_int, help="default: the policy's")
    r.add_argument("--initial-noise", choices=INITIAL_NOISE_CHOICES, help="default: the policy's")
    r.add_argument("--max-steps", type=positive_int, help="episode length limit (default: the task's)")
    r.add_argument("--start-noise", type=float, default=0.0, metavar="STD",
                   help="ALOHA: start each arm joint N(0, STD^2) rad off the fixed pose (default 0: the fixed start)")
    r.set_defaults(func=run_rollouts)

    n = actions.add_parser("info", help="print episodes, successes, lengths and action/state statistics")
    n.add_argument("dir", type=Path, help="store directory")
    n.add_argument("--json", action="store_true", help="print the summary as JSON")
    n.set_defaults(func=run_info)

    v = actions.add_parser("validate", help="report corrupt or inconsistent episodes by name")
    v.add_argument("dir", type=Path, help="store directory")
    v.set_defaults(func=run_validate)

    s = actions.add_parser("stats", help="write normalization statistics of state and action as JSON")
    s.add_argument("dir", type=Path, help="store directory")
    add_common(s, "out", out={"required": True, "help": "output JSON file"})
    s.set_defaults(func=run_stats)


def _add_env_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--control-mode", help="action space to store (default: the task's)")
    p.add_argument("--cameras", nargs="+", help="cameras to record (default: the task's)")
    p.add_argument("--no-images", action="store_true", help="record no camera at all (state-only demonstrations)")
    p.add_argument("--image-size", type=positive_int, help="square image size (default: the env preset's)")
    p.add_argument("--no-depth", action="store_true", help="do not record depth")
    p.add_argument("--oracle", action="store_true",
                   help="ALOHA and ManiSkill tasks: append the task objects' poses to the state (privileged: a state-only "
                        "policy's input, a pose readout's labels)")


def _env_overrides(args: argparse.Namespace) -> dict:
    from geoalign_rl.config import ConfigError

    out = {"depth": not args.no_depth}
    if args.control_mode:
        out["control_mode"] = args.control_mode
    if args.cameras and getattr(args, "no_images", False):
        raise ConfigError(f"--cameras {' '.join(args.cameras)} and --no-images contradict each other: give one")
    if args.cameras:
        out["cameras"] = tuple(args.cameras)
    if getattr(args, "no_images", False):
        out["cameras"], out["depth"] = (), False
    if getattr(args, "oracle", False):
        out["oracle"] = True
    if getattr(args, "oracle_tcp", False):
        out["oracle_tcp"] = True
    if args.image_size:
        out["image_size"] = args.image_size
    if getattr(args, "camera_zoom", None):
        out["camera_zoom"] = parse_camera_zoom(args.camera_zoom)
    return out


def parse_camera_zoom(items: list[str]) -> dict[str, float]:
    """``["cam_high=2"]`` -> ``{"cam_high": 2.0}``; a malformed item is a :class:`ConfigError` naming it.

    Example:
        >>> parse_camera_zoom(["cam_high=2", "cam_left_wrist=1.5"])
        {'cam_high': 2.0, 'cam_left_wrist': 1.5}
    """
    from geoalign_rl.config import ConfigError

    out = {}
    for item in items:
        name, _, factor = item.partition("=")
        try:
            value = float(factor)
        except ValueError:
            value = float("nan")
        if not name or not value > 0 or value == float("inf") or name in out:
            raise ConfigError(f"--camera-zoom {item!r} is invalid: expected CAMERA=FACTOR with a positive factor, "
                              "once per camera, e.g. cam_high=2")
        out[name] = value
    return out


def run_collect(args: argparse.Namespace) -> int:
    from geoalign_rl.rendering import configure_rendering

    configure_rendering()
    from geoalign_rl.demos.collection import CollectConfig, collect

    fields = {"task": args.task, "seed": args.seed, "max_attempts": args.max_attempts, **_env_overrides(args),
              "action_noise": args.action_noise, "noise_correlation": args.noise_correlation,
              "start_pose_noise": args.start_noise}
    if args.num is not None:
        fields["num"] = args.num
    config = CollectConfig.from_preset(args.preset, **fields)
    report = collect(config, args.out)
    print(f"{report.root}: {report.episodes}/{config.num} demonstrations of {config.task} "
          f"({report.added} added; expert success {report.episodes}/{report.attempts} seeds tried)")
    return 0 if report.episodes >= config.num else 1


def run_rollouts(args: argparse.Namespace) -> int:
    from geoalign_rl.rendering import configure_rendering

    configure_rendering()
    from geoalign_rl.policy.checkpoint import load_policy, weights_digest
    from geoalign_rl.training.rollouts import record_rollouts

    actor = load_policy(args.policy)
    actor.eval()
    actor.set_inference(initial_noise=args.initial_noise)
    report = record_rollouts(actor, args.task, args.out, seeds=range(args.seed, args.seed + args.episodes),
                             pose_source=args.pose, ensemble_decay=args.ensemble_decay,
                             replan_every=args.replan_every, policy_name=str(args.policy.resolve()),
                             policy_digest=weights_digest(args.policy),
                             **({} if args.max_steps is None else {"max_episode_steps": args.max_steps}),
                             **({"start_pose_noise": args.start_noise} if args.start_noise else {}))
    print(f"{report.root}: {report.episodes} rollouts of {args.task} ({report.added} added; "
          f"{report.successes}/{report.episodes} solved)")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from geoalign_rl.rendering import configure_rendering

    if args.format == "libero":
        from geoalign_rl.demos.libero_hdf5 import import_libero_hdf5

        report = import_libero_hdf5(args.traj, args.out, task_id=args.task, image_size=args.image_size or 128,
                                    image_flip=args.image_flip, cameras=tuple(args.cameras or ("agentview", "robot0_eye_in_hand")))
        print(f"{args.out}: {len(report.committed)} LIBERO demos imported, {len(report.skipped)} already in the store")
        return 0
    if len(args.traj) != 1:
        raise SystemExit(f"geoalign demos import: give one ManiSkill trajectory file, got {len(args.traj)}")
    args.traj = args.traj[0]
    configure_rendering()
    from geoalign_rl.demos.maniskill_import import import_maniskill

    overrides = _env_overrides(args)
    report = import_maniskill(args.traj, args.out, task_id=args.task, keep_failed=args.keep_failed,
                              control_mode=overrides.pop("control_mode", None), **overrides)
    print(f"{args.out}: {len(report.committed)} episodes imported, {len(report.failed)} dropped, "
          f"{len(report.skipped)} already in the store")
    for failure in report.failed:
        print(f"  seed {failure['seed']}: {failure['reason']}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from geoalign_rl.demos.stats import format_summary, summarize
    from geoalign_rl.demos.store import DemoStore, DemoStoreError

    try:
        summary = summarize(DemoStore(args.dir))
    except DemoStoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    return 0


def run_validate(args: argparse.Namespace) -> int:
    from geoalign_rl.demos.validate import validate_store

    problems = validate_store(args.dir)
    for problem in problems:
        print(problem)
    bad = sorted({p.where for p in problems})
    print(f"{args.dir}: {'OK' if not problems else f'{len(problems)} problem(s) in {bad}'}")
    return 1 if problems else 0


def run_stats(args: argparse.Namespace) -> int:
    from geoalign_rl.demos.stats import compute_stats, save_stats
    from geoalign_rl.demos.store import DemoStore

    stats = compute_stats(DemoStore(args.dir))
    save_stats(stats, args.out)
    print(f"wrote {args.out}: {', '.join(f'{k} [{len(v.mean)}]' for k, v in stats.items())}")
    return 0
