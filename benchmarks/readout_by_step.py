"""Where on its demonstrations an object-pose readout is precise: its error at given episode steps.

A readout policy (``geoalign train --object-pose-readout``) is trained on every frame of its
demonstrations. If it reads the cube off the images, its error is about the same at every step; if
it leans on the arm (whose path to the cube says where the cube is once the reach has begun), it
errs most at step 0, where every episode starts from the same joint state and only the images tell
the cube's place. This prints, for the training and the held-out episodes (the run's split: the
last ``--val-episodes`` successful episodes), the readout's cube-position error (cm) at each
``--steps`` entry (the episode's last frame where it is shorter). No simulator: the store's frames.

    .venv/bin/python benchmarks/readout_by_step.py runs/ladder/rung2p/train_teach_12k/policy \
        --demos runs/demos/tc_px_oracle --val-episodes 10 --steps 0 20 50 100
"""

from __future__ import annotations

import argparse


def readout_error_by_step(actor, store, episodes, steps):
    """``{step: [error_cm per episode]}`` of ``actor``'s readout at those steps of ``episodes``."""
    import torch

    from geoalign_rl.demos import ActionChunkSampler
    from geoalign_rl.training.behavior_cloning import object_position_error_cm, split_object_pose

    cfg = actor.config
    sampler = ActionChunkSampler(store, cfg.horizon, obs_keys=cfg.observation_keys())
    info = {e.index: e for e in store.episodes}
    out = {}
    for t in steps:
        rows = torch.tensor([info[i].start + min(t, info[i].stop - info[i].start - 1) for i in episodes])
        batch = split_object_pose(sampler.sample_at(rows), cfg)
        out[t] = object_position_error_cm(actor, batch, reduce=False).tolist()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", help="policy directory of a run trained with --object-pose-readout")
    p.add_argument("--demos", required=True, help="the store it was trained on")
    p.add_argument("--val-episodes", type=int, default=10, help="the run's held-out episodes per task (its --val-episodes)")
    p.add_argument("--steps", type=int, nargs="+", default=[0, 10, 20, 50, 100, 150])
    p.add_argument("--max-episodes", type=int, default=30, help="training episodes measured (the first N)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if any(t < 0 for t in args.steps):
        p.error(f"--steps {args.steps} is invalid: expected steps >= 0")

    import statistics

    import torch

    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import split_episodes

    torch.set_num_threads(args.threads)
    actor = load_policy(args.ckpt).eval()
    if not actor.config.object_pose_dim:
        p.error(f"{args.ckpt} has no object-pose readout: expected a policy trained with --object-pose-readout")
    store = DemoStore(args.demos)
    train, held = split_episodes(store, args.val_episodes)
    print("| episodes | step | median cm | mean cm | max cm | n |\n| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, episodes in (("training", train[: args.max_episodes]), ("held out", held)):
        if not episodes:
            continue
        with torch.inference_mode():
            errors = readout_error_by_step(actor, store, episodes, args.steps)
        for t, e in errors.items():
            print(f"| {name} | {t} | {statistics.median(e):.2f} | {statistics.fmean(e):.2f} | {max(e):.2f} | {len(e)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
