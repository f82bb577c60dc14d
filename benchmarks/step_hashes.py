"""Per-step digests of one env's observations under fixed actions: where do two runs part?

Issue 20 found that `geoalign eval --num-envs 4` on ManiSkill PushCube gives 3 of 20 episodes one step
longer or shorter than one env (2 envs: all equal). One-process checks ruled out lavapipe's and torch's
thread counts and the episode run before. This script drives sub-env 0 (seed ``--seed``) with the same
seeded actions, alone or as row 0 of ``--num-envs N`` worker processes, optionally with ``--hogs K``
busy processes taking the cores, and prints one sha256 prefix per step of everything the env returns
(state, images, reward, flags). Two runs' outputs ``diff`` to the first step where they part:

    python benchmarks/step_hashes.py --task maniskill/PushCube-v1 --seed 1000 --steps 60 > one.txt
    python benchmarks/step_hashes.py --task maniskill/PushCube-v1 --seed 1000 --steps 60 --num-envs 4 > four.txt
    python benchmarks/step_hashes.py --task maniskill/PushCube-v1 --seed 1000 --steps 60 --hogs 3 > hogs.txt
    diff one.txt four.txt; diff one.txt hogs.txt

The last line is the digest of all steps. The actions are the policy-free part of an evaluation: if
these agree and the evaluations do not, the difference is in the policy path, not in the envs.
``--policy DIR`` drives the envs with a checkpoint instead, executed as ``geoalign eval`` executes it
(``ReplanningPolicy``; with several envs each row alone through ``RowwiseActor``; ``--ensemble-decay``,
``--initial-noise``), and each line's digest then covers the action row 0 was given too:

    python benchmarks/step_hashes.py --policy geoalign_rl/weights/push_cube_perception_control \
        --ensemble-decay 0.01 --initial-noise zeros --seed 1000 --steps 50 [--num-envs 4]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import subprocess
import sys
from collections.abc import Iterator

import torch

from geoalign_rl import keys


def row_digest(td, row: int | None) -> str:
    """sha256 (hex, 16 digits) of every tensor leaf of ``td[row]``, in sorted key order (or of a tensor)."""
    h = hashlib.sha256()
    if isinstance(td, torch.Tensor):  # a lone tensor (row None: all of it)
        h.update(td.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]
    sub = td[row] if td.batch_dims else td
    for key in sorted(sub.keys(include_nested=True, leaves_only=True), key=str):
        if key == keys.WALL_CLOCK:  # the schedule's clock differs from run to run by design
            continue
        value = sub.get(key)
        if isinstance(value, torch.Tensor):
            h.update(str(key).encode())
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@contextlib.contextmanager
def hogs(count: int) -> Iterator[None]:
    """``count`` busy-looping processes for the duration (0: none)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="maniskill/PushCube-v1")
    p.add_argument("--seed", type=int, default=1000, help="sub-env 0's reset seed (the others: the next seeds)")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--num-envs", type=int, default=1, help="1: one env in this process; N: ParallelEnv workers")
    p.add_argument("--hogs", type=int, default=0, help="busy processes running beside (contention)")
    p.add_argument("--action-seed", type=int, default=0, help="seed of the uniform actions in the action bounds")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of this process, kept while workers run (the policy's numerics depend on it)")
    p.add_argument("--policy", help="a policy checkpoint to act instead of the seeded random actions")
    p.add_argument("--ensemble-decay", type=float, help="with --policy: ACT temporal ensembling (default: its own)")
    p.add_argument("--initial-noise", help="with --policy: where its sampler starts (default: its own)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.num_envs < 1 or args.threads < 1 or args.hogs < 0 or args.seed < 0:
        p.error("--steps, --num-envs and --threads must be >= 1, --hogs and --seed >= 0")
    from torchrl.envs import Compose, InitTracker, TransformedEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from geoalign_rl.evaluation import EpisodeSchedule
    from geoalign_rl.tasks import make_batched_env, make_env

    policy, options = None, {}
    if args.policy:
        from geoalign_rl.policy.checkpoint import load_policy
        from geoalign_rl.policy.replanning import ReplanningPolicy
        from geoalign_rl.policy.rowwise_actor import RowwiseActor

        actor = load_policy(args.policy).eval()
        actor.set_inference(initial_noise=args.initial_noise, ensemble_decay=args.ensemble_decay)
        policy = ReplanningPolicy(actor if args.num_envs == 1 else RowwiseActor(actor))  # as evaluation runs it
        options = actor.config.env_options()
    torch.set_num_threads(args.threads)
    base = (make_env(args.task, **options) if args.num_envs == 1
            else make_batched_env(args.task, args.num_envs, shared_buffers=False, num_threads=args.threads, **options))
    # as evaluation seeds its episodes and marks their first steps
    env = TransformedEnv(base, Compose(EpisodeSchedule(first_seed=args.seed), InitTracker()), auto_unwrap=False)
    batch = tuple(env.batch_size)
    spec = env.action_spec
    A = spec.shape[-1]
    low, high = spec.space.low.reshape(-1, A)[0], spec.space.high.reshape(-1, A)[0]  # sub-env 0's bounds [A]
    gen = torch.Generator().manual_seed(args.action_seed)
    actions = low + (high - low) * torch.rand(args.steps, A, generator=gen)  # [T, A]: one sequence for every row
    everything = hashlib.sha256()
    try:
        with hogs(args.hogs):
            td = env.reset()
            line = f"reset {row_digest(td, 0)}"
            print(line, flush=True)
            everything.update(line.encode())
            for t in range(args.steps):
                if policy is None:
                    td.set(keys.ACTION, actions[t].expand(*batch, A).clone())
                else:
                    # as evaluation runs it: deterministic, so the initial noise is the policy's own
                    # (zeros or state-seeded), not the global generator's
                    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
                        td = policy(td)
                td = env.step(td)
                action = td.get(keys.ACTION).reshape(-1, A)[0]
                line = f"step {t} {row_digest(td.get('next'), 0)} action {row_digest(action, None)}"
                print(line, flush=True)
                everything.update(line.encode())
                if bool(td.get(("next", "done")).reshape(-1)[0]):  # sub-env 0's episode ended: nothing more to compare
                    break
                td = td.get("next").exclude("reward", "done", "terminated", "truncated")
    finally:
        env.close()  # worker processes too, also on an error
    print(f"all {everything.hexdigest()[:16]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
