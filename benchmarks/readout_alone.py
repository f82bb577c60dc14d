"""A keypoint object-pose readout trained alone on a store's frames: does it find the object, and how fast?

Minutes instead of a policy run: only :class:`~geoalign_rl.models.keypoint_pose_readout.KeypointPoseReadout`
is trained (AdamW at a constant ``--lr``, normalized MSE on the store's privileged poses, as
``loss_pose``), on the training episodes of a store collected with ``--oracle`` (the run's split:
the last ``--val-episodes`` successful episodes held out) and, with ``--starts``, a share of each
batch from a store of start frames (``geoalign demos rollouts --max-steps 1``; its last
``--held-out-starts`` episodes are never trained on). Every ``--every`` steps it prints the mean
cube-position error (cm) on 256 held-out demonstration frames and the median on the held-out start
frames, where the arm says nothing and only the images tell where the cube is.

    .venv/bin/python benchmarks/readout_alone.py --demos runs/demos/tc_px_oracle \
        --starts runs/demos/tc_scenes_start --steps 1500 --lr 1e-3
    # --start-share 0: demonstration frames only; --jitter: the trainer's color jitter on the images
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", required=True, help="an ALOHA store collected with cameras and --oracle")
    p.add_argument("--starts", help="a store of start frames (demos rollouts --max-steps 1) of other placements")
    p.add_argument("--start-share", type=float, default=0.25, help="share of each batch from --starts (default 0.25)")
    p.add_argument("--held-out-starts", type=int, default=200, help="last episodes of --starts never trained on")
    p.add_argument("--val-episodes", type=int, default=10, help="held-out demonstrations (the run's --val-episodes)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--temperature", type=float, default=0.1, help="the spatial softmax's initial temperature")
    p.add_argument("--jitter", action="store_true", help="the trainer's color jitter (TrainConfig.color_jitter)")
    p.add_argument("--every", type=int, default=250, help="steps between reports")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    for name, least in (("steps", 1), ("batch_size", 1), ("every", 1), ("held_out_starts", 0), ("val_episodes", 0)):
        if getattr(args, name) < least:
            p.error(f"--{name.replace('_', '-')} {getattr(args, name)} is invalid: expected a number >= {least}")
    if not (0 <= args.start_share < 1) or (args.start_share > 0 and not args.starts):
        p.error(f"--start-share {args.start_share} is invalid: expected a share in [0, 1), with --starts when above 0")

    import math
    import sys
    import time
    from pathlib import Path

    import torch

    from geoalign_rl import keys
    from geoalign_rl.demos import ActionChunkSampler, DemoStore
    from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout
    from geoalign_rl.training.augment import ColorJitter
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, split_episodes, split_object_pose
    from geoalign_rl.training.config import TrainConfig

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from train_throughput import machine  # CPU model, SIMD flags, cores, load

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    store = DemoStore(args.demos)
    cfg = policy_config_for_store(store, "cpu", "rgb_only", object_pose_readout=True)
    obs = [keys.image_key(c) for c in cfg.camera_names] + [keys.STATE]
    train_eps, val_eps = split_episodes(store, args.val_episodes)
    train = ActionChunkSampler(store, cfg.horizon, obs_keys=obs, episodes=train_eps, seed=args.seed)
    jitter = ColorJitter(*TrainConfig().color_jitter) if args.jitter else None
    g = torch.Generator().manual_seed(args.seed)

    def frames(batch):
        batch = split_object_pose(batch, cfg)
        images = torch.stack([batch[keys.image_key(c)] for c in cfg.camera_names], 1)  # [N, V, 3, H, W]
        return images, batch[keys.OBJECT_POSE].float()  # [N, P]

    val_images, val_poses = (None, None)
    if val_eps:
        val = ActionChunkSampler(store, cfg.horizon, obs_keys=obs, episodes=val_eps, seed=args.seed + 1)
        val_images, val_poses = frames(val.sample(256))
    start_train = start_images = None
    n_start = round(args.start_share * args.batch_size)
    if args.starts:
        starts = DemoStore(args.starts)
        n = starts.num_episodes
        if args.held_out_starts >= n:
            p.error(f"--held-out-starts {args.held_out_starts} is invalid for {args.starts}: it has {n} episodes")
        if args.held_out_starts:
            held = ActionChunkSampler(starts, 1, obs_keys=obs, episodes=range(n - args.held_out_starts, n),
                                      successful_only=False)
            start_images, start_poses = frames(held.sample_at(held.rows))
        if n_start:
            start_train = ActionChunkSampler(starts, 1, obs_keys=obs, episodes=range(n - args.held_out_starts),
                                             successful_only=False, seed=args.seed + 2)

    readout = KeypointPoseReadout(len(cfg.camera_names), cfg.object_pose_dim)
    with torch.no_grad():
        readout.spatial_softmax.log_temperature.fill_(math.log(args.temperature))
    readout.fit(frames(train.sample(2000))[1])
    optimizer = torch.optim.AdamW(readout.parameters(), lr=args.lr)

    def error_cm(images, poses, reduce):
        with torch.no_grad():
            e = 100 * (readout.denormalize(readout(images))[:, :3] - poses[:, :3]).norm(dim=-1)
        return float(reduce(e))

    print(f"{machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{args.demos}: {len(train_eps)} training / {len(val_eps)} held-out episodes; starts {args.starts or '-'} "
          f"({n_start} of {args.batch_size} rows); lr {args.lr}, temperature {args.temperature}, jitter {args.jitter}")
    print("| step | held-out frames, mean cm | held-out start frames, median cm | s |")
    print("| ---: | ---: | ---: | ---: |")
    t0 = time.perf_counter()
    for step in range(1, args.steps + 1):
        images, poses = frames(train.sample(args.batch_size - n_start))
        if start_train is not None:
            more_images, more_poses = frames(start_train.sample(n_start))
            images, poses = torch.cat([images, more_images]), torch.cat([poses, more_poses])
        if jitter is not None:
            images = torch.stack([jitter(images[:, v], generator=g) for v in range(images.shape[1])], 1)
        loss = ((readout(images) - readout.normalize(poses)) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % args.every == 0 or step == args.steps:
            frames_cm = "-" if val_images is None else f"{error_cm(val_images, val_poses, torch.mean):.2f}"
            starts_cm = "-" if start_images is None else f"{error_cm(start_images, start_poses, torch.median):.2f}"
            print(f"| {step} | {frames_cm} | {starts_cm} | {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
