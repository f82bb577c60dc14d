"""``geoalign geometry``: render RGB-D data, post-train DA-V2, evaluate depth, cache GEP features.

Subcommands::

    geoalign geometry render --out DATA [--source mixed|maniskill|mujoco] [--preset cpu|large] [--episodes N]
                             [--objects fixed|library] [--held-out-objects N] [--shard-size N]   # resumable
    geoalign geometry import FOLDER --out DATA             # external RGB-D folder -> dataset
    geoalign geometry train  --data DATA --out RUN [--preset cpu] [--init depth_anything_v2_vits.pth]
    geoalign geometry eval   --data DATA --ckpt RUN [--split test test_objects] [--json T.json] [--markdown T.md]
    geoalign geometry cache  --demos STORE|IMAGES.npy --out CACHE [--ckpt post_trained.pth]   # resumable
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoalign_rl.cli.common import add_common, non_negative_int, positive_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    group = sub.add_parser(
        "geometry",
        help="the GEP geometry branch: render RGB-D data, post-train, evaluate, cache features",
        description="Robot-domain RGB-D data, SiLog post-training of Depth Anything V2-Small, depth metrics and the GEP feature cache.",
    )
    group.set_defaults(func=None, _parser=group)
    gsub = group.add_subparsers(dest="geometry_command", metavar="ACTION")

    p = gsub.add_parser("render", help="render an RGB-D dataset from ManiSkill and/or MuJoCo scenes (resumable)",
                        description="Renders RGB-D frames shard by shard: run the same command again and a killed "
                                    "render resumes at its first missing shard.")
    add_common(p, "out", "preset", "episodes", "seed", out={"required": True, "help": "new dataset directory"},
               preset={"help": "cpu (default), large (issue #21's 27,600-frame library set) or paper"},
               episodes={"help": "scene randomizations to render (default: the preset's)"})
    p.add_argument("--source", choices=("mixed", "maniskill", "mujoco"), help="scenes (default: the preset's)")
    p.add_argument("--objects", choices=("fixed", "library"),
                   help="MuJoCo objects: the fixed glass bottle, rod and cube, or random library scenes (default: the preset's)")
    p.add_argument("--held-out-objects", type=non_negative_int, metavar="N",
                   help="extra MuJoCo episodes with the policy evaluation's props, the test_objects split (library only)")
    p.add_argument("--maniskill-fraction", type=float, help="with --source mixed: the fraction of ManiSkill episodes")
    p.add_argument("--shard-size", type=positive_int, help="episodes per shard (default: the preset's)")
    p.add_argument("--frames-per-episode", type=positive_int, help="frames per episode (default: the preset's)")
    p.add_argument("--size", type=positive_int, nargs=2, metavar=("W", "H"), help="camera image size (default: the preset's)")
    p.add_argument("--tasks", nargs="+", help="ManiSkill task ids (default: the preset's)")
    p.add_argument("--no-raw-depth", action="store_true", help="do not store the sensor-like raw depth")
    p.set_defaults(func=_render)

    p = gsub.add_parser("import", help="convert an external RGB-D folder (rgb/, depth/, intrinsics/) into a dataset")
    p.add_argument("folder", type=Path, help="folder with rgb/*.png|jpg and depth/*.png (16-bit mm) or *.npy (m)")
    add_common(p, "out", "seed", out={"required": True, "help": "new dataset directory"})
    p.set_defaults(func=_import)

    p = gsub.add_parser("train", help="post-train DA-V2-Small with SiLog on a dataset's train split (resumable)")
    p.add_argument("--data", type=Path, required=True, help="dataset directory (geoalign geometry render)")
    add_common(p, "out", "preset", out={"required": True, "help": "run directory (resumes if it has train_state.pt)"})
    p.add_argument("--init", type=Path, help="official-layout starting weights (default: random init)")
    p.add_argument("--epochs", type=positive_int, help="override the preset's epochs")
    p.add_argument("--batch-size", type=positive_int, help="override the preset's batch size")
    p.add_argument("--image-size", type=positive_int, help="override the preset's image size (multiple of 14)")
    p.add_argument("--precision", choices=("float32", "bfloat16", "auto"), help="override the preset's precision")
    p.set_defaults(func=_train)

    p = gsub.add_parser("eval", help="depth metrics table: post-trained vs before post-training")
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    add_common(p, "ckpt", ckpt={"required": True, "help": "run directory (post_trained.pth + before.pth) or a weights file"})
    p.add_argument("--before", type=Path, help="weights before post-training (default: RUN/before.pth)")
    p.add_argument("--split", nargs="+", default=["test", "test_objects"], choices=("train", "val", "test", "test_objects", "all"),
                   help="splits, each with its per-pixel-class tables (default: test test_objects; a split the "
                        "dataset lacks is skipped with a note)")
    p.add_argument("--image-size", type=positive_int, help="input size (default: the run's, else 518)")
    p.add_argument("--json", type=Path, help="also write the tables as JSON here")
    p.add_argument("--markdown", type=Path, help="also write the tables as Markdown here")
    p.set_defaults(func=_eval)

    p = gsub.add_parser("cache", help="precompute GEP features for a demonstration store (memory-mapped)")
    p.add_argument("--demos", type=Path, required=True, help="memmapped TensorDict store with observation/image/<camera>, or a uint8 .npy [N, V, 3, H, W]")
    add_common(p, "out", "preset", "ckpt", out={"required": True, "help": "new cache directory (run again, an interrupted build resumes)"}, ckpt={"help": "GEP weights (official layout); default: random init"})
    p.add_argument("--cameras", nargs="+", help="camera names, in view order (default: all, sorted)")
    p.add_argument("--batch-size", type=positive_int, default=8, help="frames per encoder call (default: 8)")
    p.add_argument("--precision", choices=("float32", "bfloat16", "auto"), default="auto", help="encoder precision (default: auto)")
    p.set_defaults(func=_cache)


def _render(args: argparse.Namespace) -> int:
    from geoalign_rl.geometry.render import RenderConfig, render_dataset

    over = {"seed": args.seed, "raw_depth": not args.no_raw_depth}
    for name, value in (("source", args.source), ("episodes", args.episodes), ("frames_per_episode", args.frames_per_episode),
                        ("tasks", args.tasks), ("objects", args.objects), ("held_out_objects", args.held_out_objects),
                        ("maniskill_fraction", args.maniskill_fraction), ("shard_size", args.shard_size)):
        if value is not None:
            over[name] = tuple(value) if name == "tasks" else value
    if args.size:
        over["width"], over["height"] = args.size
    cfg = RenderConfig.from_preset(args.preset, **over)
    ds = render_dataset(cfg, args.out)
    print(f"wrote {ds.path}: {len(ds)} frames, {ds.meta['episodes']} episodes, splits " + json.dumps({k: len(v) for k, v in ds.splits.items()}) + " episodes")
    return 0


def _import(args: argparse.Namespace) -> int:
    from geoalign_rl.geometry.dataset import import_rgbd_folder

    ds = import_rgbd_folder(args.folder, args.out, seed=42 if args.seed == 0 else args.seed)
    print(f"wrote {ds.path}: {len(ds)} frames, {ds.meta['episodes']} episodes")
    return 0


def _train(args: argparse.Namespace) -> int:
    from geoalign_rl.geometry.train import PostTrainConfig, post_train

    over = {k: v for k, v in (("epochs", args.epochs), ("batch_size", args.batch_size), ("image_size", args.image_size), ("precision", args.precision)) if v is not None}
    cfg = PostTrainConfig.from_preset(args.preset, **over)
    path = post_train(cfg, args.data, args.out, init=args.init)
    print(f"post-trained weights: {path} (before post-training: {path.parent / 'before.pth'})")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from geoalign_rl.atomic import atomic_write_text
    from geoalign_rl.geometry.dataset import RGBDDataset
    from geoalign_rl.geometry.depth_report import depth_report, report_markdown
    from geoalign_rl.geometry.train import default_device
    from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2

    ckpt = Path(args.ckpt)
    run = ckpt if ckpt.is_dir() else None
    after = run / "post_trained.pth" if run else ckpt
    before = args.before or (run / "before.pth" if run else None)
    size = args.image_size
    if size is None and run and (run / "config.json").is_file():
        size = json.loads((run / "config.json").read_text())["image_size"]
    size = size or 518
    ds = RGBDDataset(args.data)
    models = {}
    if before is not None:
        models["before post-training"] = load_depth_anything_v2(before).to(default_device())
    models["post-trained"] = load_depth_anything_v2(after).to(default_device())
    report = depth_report(ds, models, tuple(dict.fromkeys(args.split)), size)
    text = report_markdown(report)
    print(text)
    if args.json:
        atomic_write_text(args.json, json.dumps(report, indent=1))
    if args.markdown:
        atomic_write_text(args.markdown, text)
    return 0 if report["splits"] else 1


def _cache(args: argparse.Namespace) -> int:
    import numpy as np

    from geoalign_rl.geometry.cache import build_feature_cache, images_from_tensordict
    from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder

    if args.demos.suffix == ".npy":
        images = np.load(args.demos, mmap_mode="r")
        cameras = args.cameras
    else:
        images, cameras = images_from_tensordict(args.demos, args.cameras)
    views = images.shape[1]
    cfg = GEPConfig.from_preset(args.preset, num_views=views, checkpoint=None if args.ckpt is None else str(args.ckpt), precision=args.precision)
    cache = build_feature_cache(GEPEncoder(cfg), images, args.out, batch_size=args.batch_size, cameras=cameras)
    print(f"wrote {cache.path}: features {tuple(cache.features.shape)} float16")
    return 0
