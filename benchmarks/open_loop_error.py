"""Open-loop action error of trained policies on one store's held-out demonstrations, side by side.

Training logs ``val_action_error`` on its own store's last ``--val-episodes`` demonstrations; a policy
trained on another store (e.g. DART demonstrations, whose held-out states are perturbed too) logs it
on other frames, so the two numbers do not compare. This benchmark scores every checkpoint on the
same frames: the last ``--episodes`` successful episodes per task of ``--demos``
(:func:`~geoalign_rl.training.behavior_cloning.split_episodes`), 256 chunks evenly spaced over them
(:func:`~geoalign_rl.training.behavior_cloning.held_out_batch`), each chunk sampled as at evaluation
(the policy's initial noise, deterministic). Pick frames that no compared policy trained on.

    .venv/bin/python benchmarks/open_loop_error.py R/train/a/policy R/train/b/policy --demos R/demos/plate_top_1000
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpts", nargs="+", type=Path, help="policy directories (geoalign train's OUT/policy)")
    p.add_argument("--demos", required=True, type=Path, help="the store whose held-out episodes are scored")
    p.add_argument("--episodes", type=int, default=10, help="held-out episodes per task: the store's last (default 10)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid: expected a positive number of held-out episodes")

    import torch

    from geoalign_rl import keys
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import held_out_batch, open_loop_action_error, split_episodes

    torch.set_num_threads(args.threads)
    store = DemoStore(args.demos)
    _, held_out = split_episodes(store, args.episodes)
    print(f"| policy | open-loop action error on {args.demos} (its last {args.episodes} episodes per task) |")
    print("| --- | ---: |")
    for ckpt in args.ckpts:
        actor = load_policy(ckpt)
        actor.eval()
        want = actor.config.state_dim + actor.config.object_pose_dim
        if store.schema["/".join(keys.STATE)]["shape"][-1] != want:
            p.error(f"{ckpt} reads a {want}-D stored state: {args.demos} holds "
                    f"{store.schema['/'.join(keys.STATE)]['shape'][-1]}-D states (another oracle layout)")
        batch = held_out_batch(store, actor.config, held_out)
        print(f"| {ckpt} | {open_loop_action_error(actor, batch):.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
