"""How precise must a pose estimate be? An oracle-state policy fed true poses shifted by a fixed offset.

The learning ladder's rung-1 policies read the task objects' true poses (``oracle_state=True``). A
pixel policy that estimates the poses first (an object-pose readout) hands such a controller an
estimate instead; this benchmark says how much error the controller tolerates. For each ``--offset-cm
d`` every episode runs with the first object's ``x, y`` shifted by ``d`` cm in a direction drawn from
the episode seed (the same directions for every ``d``), held for the whole episode: a bias, the kind of
error a readout that misjudges the scene makes. Rows: successes with the Wilson 95% interval.

    .venv/bin/python benchmarks/oracle_pose_tolerance.py CONTROL/policy --task aloha/transfer_cube \
        --episodes 20 --seed 2000 --offset-cm 0 1 2 3 --ensemble-decay 0.01
"""

from __future__ import annotations

import argparse
import math
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", help="an oracle-state policy directory (geoalign train on a store collected with --oracle)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=2000, help="first seed (validation seeds: keep them apart from the test seeds)")
    p.add_argument("--offset-cm", type=float, nargs="+", default=[0.0, 1.0, 2.0, 3.0])
    p.add_argument("--ensemble-decay", type=float, default=None, help="ACT temporal ensembling (default: the policy's)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid: expected at least 1")

    import torch
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModuleBase

    from geoalign_rl import keys
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.reporting.wilson import wilson_interval
    from geoalign_rl.tasks import make_env

    torch.set_num_threads(args.threads)
    actor = load_policy(args.ckpt)
    actor.eval()
    if not actor.config.oracle_state:
        p.error(f"{args.ckpt} is not an oracle-state policy (its config has oracle_state=False)")
    env = make_env(args.task, **actor.config.env_options())
    first = next(i for i, name in enumerate(env.state_layout)
                 if name.startswith("oracle/"))  # the first object's x (ALOHA's oracle layout: x, y, z first)

    class Shifted(TensorDictModuleBase):
        """``policy`` fed the state with the first object's x, y moved by ``offset`` metres."""

        def __init__(self, policy, offset: float):
            super().__init__()
            self.policy, self.offset = policy, offset
            self.in_keys, self.out_keys = policy.in_keys, policy.out_keys

        def forward(self, td: TensorDictBase) -> TensorDictBase:
            state = td.get(keys.STATE)
            seeds = td.get(keys.SEED).reshape(-1).tolist()
            angle = torch.tensor([2 * math.pi * ((s * 0.6180339887) % 1.0) for s in seeds])  # [B] per episode
            shift = self.offset * torch.stack([angle.cos(), angle.sin()], -1).reshape(*state.shape[:-1], 2)
            moved = state.clone()
            moved[..., first:first + 2] += shift.to(state.dtype)
            td.set(keys.STATE, moved)
            try:
                out = self.policy(td)
            finally:
                td.set(keys.STATE, state)
            out.set(keys.STATE, state)
            return out

    print(f"| offset (cm) | success ({args.episodes} episodes, seeds {args.seed}+) | wall s |")
    print("| ---: | --- | ---: |")
    try:
        for d in args.offset_cm:
            policy = Shifted(ReplanningPolicy(actor, ensemble_decay=args.ensemble_decay), d / 100)
            t0 = time.perf_counter()
            with torch.inference_mode():
                records = evaluate(env, policy, num_episodes=args.episodes, seed=args.seed, task=args.task)
            k, n = sum(r.success for r in records), len(records)
            lo, hi = wilson_interval(k, n)
            print(f"| {d:g} | {k}/{n} = {100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
