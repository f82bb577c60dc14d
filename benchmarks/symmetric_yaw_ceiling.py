"""What feeding a rung-1 controller its objects' yaws modulo their symmetry costs it (rung 3's ceiling).

A composed policy (`geoalign policy compose`, rung 3) gives its controller a cube's yaw only modulo a
quarter turn (``SymmetricYaw``, ``geoalign_rl/policy/symmetric_yaw.py``: a camera cannot tell more), while
the controller was trained on the true quaternion and harmonics. This runs the controller on its oracle
env (joint state and true poses, nothing rendered) twice on the same seeds: with the true oracle state
(``true``), and with every symmetric body's yaw entries rewritten from their n-fold harmonic as the
composition does (``symmetric``). The gap is what the symmetry costs a composed policy whose readout is
perfect. Prints both success rates with Wilson 95% intervals; ``--out DIR`` keeps the episode records as
JSON. Use validation seeds (the ladder's 2000+), not the test seeds.

    .venv/bin/python benchmarks/symmetric_yaw_ceiling.py benchmarks/ladder_policies/plate_top --task aloha/plate_top \
        --episodes 50 --seed 2000 --ensemble-decay 0.01
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from geoalign_rl import keys

SOURCES = ("true", "symmetric")


class SymmetricYawFed(TensorDictModuleBase):
    """``controller`` with the oracle entries ``pose[start:]`` of its state passed through ``symmetric_yaw``
    (the input's state is given back unchanged). ``config`` is the controller's, so ``ReplanningPolicy`` runs it.

    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> from geoalign_rl.policy.symmetric_yaw import SymmetricYaw
    >>> from tensordict import TensorDict
    >>> controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=7, oracle_state=True)).eval()
    >>> fed = SymmetricYawFed(controller, SymmetricYaw(["b/cos4yaw", "b/sin4yaw", "b/cos1yaw"], {"b": 4}), start=4)
    >>> td = TensorDict({keys.STATE: torch.zeros(7), keys.INSTRUCTION: "pick"}, [])
    >>> fed(td)[keys.ACTION_CHUNK].shape, td[keys.STATE].tolist()   # the state as the env gave it
    (torch.Size([4, 3]), [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    """

    def __init__(self, controller, symmetric_yaw, start: int):
        super().__init__()
        self.controller, self.symmetric_yaw, self.start = controller, symmetric_yaw, int(start)
        self.in_keys, self.out_keys = list(controller.in_keys), [keys.ACTION_CHUNK]

    @property
    def config(self):
        return self.controller.config

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(keys.STATE)  # [*B, S + P]
        seen = torch.cat([state[..., :self.start], self.symmetric_yaw(state[..., self.start:])], dim=-1)
        tensordict.set(keys.STATE, seen)
        try:
            chunk = self.controller(tensordict).get(keys.ACTION_CHUNK)  # [*B, H, A]
        finally:
            tensordict.set(keys.STATE, state)
        tensordict.set(keys.ACTION_CHUNK, chunk)
        return tensordict


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controller", help="a state-only oracle policy directory (rung 1, e.g. benchmarks/ladder_policies/plate_top)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=2000, help="first seed (validation seeds: keep them apart from the test seeds)")
    p.add_argument("--sources", nargs="+", default=list(SOURCES), choices=SOURCES)
    p.add_argument("--ensemble-decay", type=float, default=None, help="ACT temporal ensembling (default: the policy's)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's budget")
    p.add_argument("--out", type=Path, help="write <source>.json here (the episode records)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes} is invalid: expected at least 1")

    from geoalign_rl.config import ConfigError
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.checkpoint import demo_seed_overlap, load_policy, read_demo_seeds
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.policy.symmetric_yaw import SymmetricYaw
    from geoalign_rl.reporting.wilson import wilson_interval
    from geoalign_rl.tasks import make_env

    torch.set_num_threads(args.threads)
    try:
        controller = load_policy(args.controller, single="the symmetric-yaw ceiling").eval()
        seeds = read_demo_seeds(args.controller)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        p.error(f"{args.controller}: {e}")
    if not controller.config.oracle_state or controller.config.oracle_tcp:
        p.error(f"{args.controller} reads oracle_state={controller.config.oracle_state}, oracle_tcp="
                f"{controller.config.oracle_tcp}: expected a rung-1 state-only policy without TCP entries (one a "
                "composed policy can use)")
    if seeds is not None and args.task not in seeds:
        p.error(f"{args.controller} was trained on {sorted(seeds)}: expected a controller of --task {args.task}")
    overlap = demo_seed_overlap(seeds[args.task], args.seed, args.episodes, args.task) if seeds else None
    if overlap:
        p.error(f"{overlap}: expected seeds no demonstration used (the ladder's validation seeds 2000+)")
    options = dict(controller.config.env_options())
    if args.max_episode_steps:
        options["max_episode_steps"] = args.max_episode_steps
    env = make_env(args.task, **options)
    try:
        try:
            controller.config.check_env(env)
        except ConfigError as e:
            p.error(f"{args.controller} does not fit {args.task}'s oracle env: {e}")
        layout = tuple(env.state_layout)
        orders = dict(getattr(env, "oracle_yaw_symmetry", {}) or {})
        if not orders:
            p.error(f"{args.task} has no body seen modulo a turn (its oracle env serves no oracle_yaw_symmetry)")
        start = next(i for i, name in enumerate(layout) if name.startswith("oracle/"))
        symmetric = SymmetricYaw(layout[start:], orders)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
        for source in args.sources:
            chunks = controller if source == "true" else SymmetricYawFed(controller, symmetric, start)
            policy = ReplanningPolicy(chunks, ensemble_decay=args.ensemble_decay)
            t0 = time.perf_counter()
            with torch.inference_mode():
                records = evaluate(env, policy, num_episodes=args.episodes, seed=args.seed, task=args.task)
            wall = time.perf_counter() - t0
            k, n = sum(r.success for r in records), len(records)
            lo, hi = wilson_interval(k, n)
            print(f"{source}: {k}/{n} = {100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] "
                  f"(seeds {args.seed}-{args.seed + n - 1}, symmetric bodies {orders}, {wall:.0f} s)", flush=True)
            if args.out:
                path = args.out / f"{source}.json"
                tmp = path.with_suffix(".json.tmp")
                tmp.write_text(json.dumps({"source": source, "controller": str(args.controller), "task": args.task,
                                           "seed": args.seed, "wall_s": wall,
                                           "records": [dataclasses.asdict(r) for r in records]}))
                tmp.replace(path)
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
