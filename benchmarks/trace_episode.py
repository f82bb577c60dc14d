"""A text trace of a trained policy's ALOHA episodes: where the objects, the grippers and the task's checks are.

For a failure that the success rate alone does not explain (does the policy grasp? carry past the
target? never release?), this prints, every ``--every`` steps of each seeded episode, every free
object's position, each arm's TCP (the point between its fingertips), each gripper's opening and
commanded opening, and the task's boolean checks (``env.last_info``: grasped, released, on the plate,
...). The policy runs as ``geoalign eval`` runs it (its replanning, or ACT ensembling with
``--ensemble-decay``). Trace validation seeds, never the test seeds a result is reported on.

    .venv/bin/python benchmarks/trace_episode.py R/train/plate_top/policy --task aloha/plate_top --seed 2005 \\
        --ensemble-decay 0.01 --every 5
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", type=Path, help="policy directory (geoalign train's OUT/policy)")
    p.add_argument("--task", required=True, help="an aloha/ task, e.g. aloha/plate_top")
    p.add_argument("--seed", type=int, nargs="+", required=True, help="episode seeds (validation seeds)")
    p.add_argument("--every", type=int, default=10, help="print every this many steps (default 10)")
    p.add_argument("--ensemble-decay", type=float, help="ACT temporal ensembling (default: the policy's)")
    p.add_argument("--initial-noise", help="where the flow sampler starts (default: the policy's)")
    p.add_argument("--max-steps", type=int, help="cap on steps (default: the task's budget)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if not args.task.startswith("aloha/"):
        p.error(f"--task {args.task} is invalid: expected an aloha/ task (the trace reads MuJoCo bodies)")
    if args.every < 1:
        p.error(f"--every {args.every} is invalid: expected a positive number of steps")

    import mujoco
    import numpy as np
    import torch
    from torchrl.envs import InitTracker, TransformedEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    from geoalign_rl import keys
    from geoalign_rl.envs.aloha import ALOHA_STATE_LAYOUT, tcp_position
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.tasks import make_env

    torch.set_num_threads(args.threads)
    actor = load_policy(args.ckpt)
    actor.eval()
    if args.initial_noise:
        actor.set_inference(initial_noise=args.initial_noise)
    env = make_env(args.task, **actor.config.env_options())
    actor.config.check_env(env)
    model = env.physics.model
    objects = [model.body(int(model.jnt_bodyid[j])).name for j in range(model.njnt)
               if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    grippers = [ALOHA_STATE_LAYOUT.index(f"{side}_gripper") for side in ("left", "right")]
    tenv = TransformedEnv(env, InitTracker())
    budget = args.max_steps or env.max_episode_steps

    def fmt(xyz) -> str:
        return "(" + ", ".join(f"{v:+.3f}" for v in np.asarray(xyz)) + ")"

    try:
        for seed in args.seed:
            policy = ReplanningPolicy(actor, ensemble_decay=args.ensemble_decay)
            td = tenv.reset(seed=seed)  # the keyword reaches the base env through the transform
            print(f"seed {seed}: " + "  ".join(f"{o} {fmt(env.physics.body_pos(o))}" for o in objects))
            for t in range(budget):
                with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
                    td = policy(td)
                td = tenv.step(td)
                info, state, action = env.last_info, td["next", keys.STATE], td[keys.ACTION]
                done = bool(td["next", keys.DONE])
                if t % args.every == 0 or done:
                    checks = " ".join(f"{k}={int(v)}" for k, v in info.items() if isinstance(v, (bool, np.bool_)))
                    arms = "  ".join(f"{side} tcp {fmt(tcp_position(env.physics, side))} grip "
                                     f"{float(state[i]):.2f}->{float(action[i]):.2f}"
                                     for side, i in zip(("left", "right"), grippers))
                    where = "  ".join(f"{o} {fmt(env.physics.body_pos(o))}" for o in objects)
                    print(f"  t{t:3d} {where}  {arms}  {checks}", flush=True)
                if done:
                    print(f"  end at step {t + 1}: success={bool(info.get('success', False))}")
                    break
                td = step_mdp(td)
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
