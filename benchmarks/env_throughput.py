"""Env throughput: the TorchRL wrappers against the raw simulator loop, and batched envs.

Wrapper overhead: for ManiSkill (PickCube-v1, base + hand camera) and ALOHA (transfer_cube, three
cameras), blocks of ``--steps`` steps alternate between the raw simulator loop and the wrapped env
on the same simulator instance, same cameras, same resolution and the same pre-drawn actions;
resets are outside the timed blocks. The raw ManiSkill loop is ``env.step(action)`` of the
ManiSkill env itself (it renders the cameras and evaluates the task); the raw ALOHA loop writes
``ctrl``, runs the same physics substeps, renders the same cameras with ``mujoco.Renderer`` and
runs the task's evaluation and reward, i.e. everything but the TorchRL adapter. Reported: median steps/s
per side and the overhead ``1 - wrapped / raw``.

Batched: aggregate steps/s of ``make_batched_env(task, n)`` (``ParallelEnv``, spawn) for each
``--batched`` n, stepping with random actions (auto-resets included).

Run from the repository root::

    .venv/bin/python benchmarks/env_throughput.py --sim all --out benchmarks/env_throughput.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import torch

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.tasks import make_batched_env, make_env



def _time_wrapped(env, seed: int, actions) -> float:
    """Seconds for the wrapped env to step through ``actions`` after a reset with ``seed``."""
    env.set_seed(seed)
    td = env.reset()
    t = time.perf_counter()
    for a in actions:
        td = env.step(td.set(keys.ACTION, a))["next"]
    return time.perf_counter() - t

def _median_rate(times: list[float], steps: int) -> float:
    return steps / statistics.median(times)


def maniskill_overhead(steps: int, repeats: int, image_size: int) -> dict:
    env = make_env("maniskill/PickCube-v1", cameras=("base_camera", "hand_camera"), image_size=image_size)
    raw = env.simulator
    actions = torch.rand(repeats, steps, env.action_dim) * 2 - 1
    raw_t, wrapped_t = [], []
    for r in range(repeats):
        raw.reset(seed=r)
        t = time.perf_counter()
        for a in actions[r]:
            raw.step(a.reshape(1, -1))
        raw_t.append(time.perf_counter() - t)

        wrapped_t.append(_time_wrapped(env, r, actions[r]))
    env.close()
    return _row("maniskill/PickCube-v1", env.camera_names, image_size, steps, raw_t, wrapped_t)


def aloha_overhead(steps: int, repeats: int, image_size: int) -> dict:
    import mujoco

    env = make_env("aloha/transfer_cube", image_size=image_size)
    model, data = env.physics.model, env.physics.data
    cams = [model.camera(env.camera_aliases.get(c, c)).id for c in env.camera_names]
    renderer = mujoco.Renderer(model, image_size, image_size)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    actions = low + (high - low) * torch.rand(repeats, steps, env.action_dim)
    raw_t, wrapped_t = [], []
    for r in range(repeats):
        env.set_seed(r)
        env.reset()
        t = time.perf_counter()
        for a in actions[r].double().numpy():
            # the same ctrl mapping (arm joints, gripper normalization), physics substeps, state
            # and task logic (evaluation, reward) any env step runs
            env.simulate(a)
            for cam in cams:
                renderer.update_scene(data, camera=cam)
                renderer.render()
        raw_t.append(time.perf_counter() - t)

        wrapped_t.append(_time_wrapped(env, r, actions[r]))
    renderer.close()
    env.close()
    return _row("aloha/transfer_cube", env.camera_names, image_size, steps, raw_t, wrapped_t)


def _row(task, cameras, image_size, steps, raw_t, wrapped_t) -> dict:
    raw, wrapped = _median_rate(raw_t, steps), _median_rate(wrapped_t, steps)
    return {
        "task": task,
        "cameras": list(cameras),
        "image_size": image_size,
        "raw_steps_per_s": round(raw, 2),
        "wrapped_steps_per_s": round(wrapped, 2),
        "overhead": round(1 - wrapped / raw, 4),
        "blocks": len(raw_t),
        "steps_per_block": steps,
    }


def batched_throughput(task: str, num_envs: int, steps: int, image_size: int, cameras) -> dict:
    t0 = time.perf_counter()
    env = make_batched_env(task, num_envs, image_size=image_size, cameras=cameras)
    td = env.reset()
    build = time.perf_counter() - t0
    for _ in range(2):  # warm-up
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    t = time.perf_counter()
    for _ in range(steps):
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    elapsed = time.perf_counter() - t
    env.close()
    return {
        "task": task,
        "num_envs": num_envs,
        "cameras": list(cameras),
        "image_size": image_size,
        "aggregate_steps_per_s": round(num_envs * steps / elapsed, 2),
        "build_and_reset_s": round(build, 1),
        "batched_steps": steps,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", choices=("maniskill", "aloha", "all"), default="all")
    p.add_argument("--steps", type=int, default=20, help="steps per timed block")
    p.add_argument("--repeats", type=int, default=5, help="timed blocks per side")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--batched", type=int, nargs="*", default=[1, 2, 4], help="sub-env counts")
    p.add_argument("--batched-steps", type=int, default=20)
    p.add_argument("--out", type=str, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    result = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_avg_at_start": os.getloadavg(),
            "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "(unset)"),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
            "torch_threads": torch.get_num_threads(),
        },
        "overhead": [],
        "batched": [],
    }
    sims = ("maniskill", "aloha") if args.sim == "all" else (args.sim,)
    for sim in sims:
        fn = maniskill_overhead if sim == "maniskill" else aloha_overhead
        row = fn(args.steps, args.repeats, args.image_size)
        print(json.dumps(row), flush=True)
        result["overhead"].append(row)
    for sim in sims:
        task, cams = (
            ("maniskill/PickCube-v1", ("base_camera", "hand_camera"))
            if sim == "maniskill"
            else ("aloha/transfer_cube", ("cam_high", "cam_left_wrist", "cam_right_wrist"))
        )
        for n in args.batched:
            row = batched_throughput(task, n, args.batched_steps, args.image_size, cams)
            print(json.dumps(row), flush=True)
            result["batched"].append(row)
    result["machine"]["load_avg_at_end"] = os.getloadavg()
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
