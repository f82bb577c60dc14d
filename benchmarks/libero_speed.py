"""Steps/s of the LIBERO wrapper (two cameras) against LIBERO's raw loop, and the 8,000-rollout wall time.

Measures, for each image size: the full wrapper (``make_env(task, image_size=S)``: ``agentview`` +
``robot0_eye_in_hand``, fast render, flips, 8-D state, TensorDicts) stepping random actions; LIBERO's
raw ``OffScreenRenderEnv`` loop with the same cameras and size, with robosuite's default rendering
(4x multisampling, shadows) and with the wrapper's fast settings applied by hand;
the raw loop without cameras (physics and controller only); and the reset time (in place and hard).
Each rate is the median over ``--repeats`` blocks of ``--steps`` steps; the blocks of the wrapper
and the two raw loops alternate (one process, three envs), so load changes hit them alike. ``--workers N`` also runs N
wrapper processes at once and reports their summed rate. Writes JSON (``--out``) and prints the
Markdown rows and the protocol estimate.

Run: ``python benchmarks/libero_speed.py --sizes 128 224 --steps 30 --repeats 3 --workers 2 --out benchmarks/libero_speed.json``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time

TASK = "libero_spatial/pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
# The paper's protocol: 4 suites x 10 tasks x 200 rollouts; episode = settle steps + the suite's budget at most.
PROTOCOL = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
ROLLOUTS_PER_SUITE = 2000


class _Wrapper:
    """The full wrapper: make_env(TASK) with two cameras, random actions."""

    def __init__(self, size: int):
        import torch

        from geoalign_rl.tasks import make_env

        self.torch = torch
        self.env = make_env(TASK, image_size=size, max_episode_steps=10_000)
        self.gen = torch.Generator().manual_seed(0)
        self.td = None

    def reset(self, r: int) -> None:
        from tensordict import TensorDict

        from geoalign_rl import keys

        self.td = self.env.reset(TensorDict({keys.SEED: self.torch.tensor([r])}, []))

    def block(self, steps: int) -> float:
        from geoalign_rl import keys

        t = time.perf_counter()
        for _ in range(steps):
            self.td = self.env.step(self.td.set(keys.ACTION, self.torch.rand(7, generator=self.gen) * 2 - 1))["next"]
        return steps / (time.perf_counter() - t)

    def close(self) -> None:
        self.env.close()


class _Raw:
    """LIBERO's own loop: OffScreenRenderEnv.step(action), robosuite's rendering or the fast settings."""

    def __init__(self, size: int, cameras: bool = True, fast: bool = False, hard_reset: bool = False):
        import numpy as np

        from geoalign_rl.envs.libero import load_benchmark

        libero_pkg, bench = load_benchmark("libero_spatial")
        from libero.libero.envs import OffScreenRenderEnv

        task = bench.get_task(0)
        bddl = os.path.join(libero_pkg.get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
        self.env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=size, camera_widths=size, hard_reset=hard_reset,
                                      use_camera_obs=cameras, has_offscreen_renderer=cameras)
        self.init = bench.get_task_init_states(0)
        self.rng = np.random.default_rng(0)
        self.fast = fast

    def _current(self) -> None:  # robosuite renders into whichever GL context is current
        context = self.env.sim._render_context_offscreen
        if context is not None:
            context.gl_ctx.make_current()
        return context

    def reset(self, r: int) -> float:
        t = time.perf_counter()
        self.env.reset()
        context = self._current()
        if self.fast and context is not None:  # the wrapper's render settings, applied by hand
            from geoalign_rl.envs.mujoco import fast_render_settings

            fast_render_settings(self.env.sim.model._model)
            if context.con.offSamples != 0:
                context.con.free()
                context._set_mujoco_context_and_buffers()
        self.env.set_init_state(self.init[r])
        return time.perf_counter() - t

    def block(self, steps: int) -> float:
        self._current()
        t = time.perf_counter()
        for _ in range(steps):
            self.env.step(self.rng.uniform(-1, 1, 7))
        return steps / (time.perf_counter() - t)

    def close(self) -> None:
        context = self.env.sim._render_context_offscreen
        if context is not None:
            context.con.free()
            context.gl_ctx.free()
        self.env.close()


def _interleaved(size: int, steps: int, repeats: int) -> dict:
    """Blocks of the wrapper and both raw loops alternate, so load changes hit all three alike."""
    loops = {"wrapper": _Wrapper(size), "raw": _Raw(size), "raw_fast_render": _Raw(size, fast=True)}
    rates: dict[str, list[float]] = {name: [] for name in loops}
    resets: dict[str, list[float]] = {name: [] for name in loops}
    try:
        for r in range(repeats):
            for name, loop in loops.items():
                t = time.perf_counter()
                loop.reset(r)
                resets[name].append(time.perf_counter() - t)
                rates[name].append(loop.block(steps))
    finally:
        for loop in loops.values():
            loop.close()
    return {name: {"steps_per_s": statistics.median(rates[name]), "runs": rates[name],
                   "reset_s": statistics.median(resets[name])} for name in loops}


def _worker(args):
    size, steps, repeats, queue = args
    loop = _Wrapper(size)
    try:
        loop.reset(0)
        loop.block(2)  # warm up before the timed blocks
        queue.put(statistics.median(loop.block(steps) for _ in range(repeats)))
    finally:
        loop.close()


def _parallel(size: int, steps: int, repeats: int, workers: int) -> float:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=((size, steps, repeats, queue),)) for _ in range(workers)]
    for p in procs:
        p.start()
    rates = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(rates)


def _physics(steps: int, repeats: int) -> dict:
    loop = _Raw(128, cameras=False)
    try:
        rates = []
        resets = []
        for r in range(repeats):
            resets.append(loop.reset(r))
            rates.append(loop.block(steps))
    finally:
        loop.env.close()
    return {"steps_per_s": statistics.median(rates), "runs": rates, "reset_s": statistics.median(resets)}


def _hard_reset_s(repeats: int) -> float:
    loop = _Raw(128, hard_reset=True)
    try:
        return statistics.median(loop.reset(r) for r in range(repeats))
    finally:
        loop.close()


def protocol_hours(steps_per_s: float, reset_s: float, workers: int = 1, fraction: float = 1.0) -> float:
    """Wall hours of the 8,000 rollouts: episodes x ((settle + fraction x budget) / rate + reset), over workers.

    ``reset_s`` is the reset without the settle steps (LIBERO's reset + ``set_init_state``).
    """
    total = 0.0
    for budget in PROTOCOL.values():
        steps = 10 + fraction * budget
        total += ROLLOUTS_PER_SUITE * (steps / steps_per_s + reset_s)
    return total / workers / 3600


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 224])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=0, help="also time N wrapper processes at once (0: skip)")
    parser.add_argument("--out", default="benchmarks/libero_speed.json")
    args = parser.parse_args(argv)
    from geoalign_rl.rendering import configure_rendering

    configure_rendering()
    results = {"task": TASK, "steps": args.steps, "repeats": args.repeats, "cpus": os.cpu_count(),
               "loadavg_start": os.getloadavg(), "sizes": {}}
    results["raw_no_cameras"] = physics = _physics(args.steps, args.repeats)
    results["raw_hard_reset_s"] = _hard_reset_s(args.repeats)
    for size in args.sizes:
        row = _interleaved(size, args.steps, args.repeats)
        if args.workers > 1:
            row[f"wrapper_x{args.workers}_total_steps_per_s"] = _parallel(size, args.steps, args.repeats, args.workers)
        results["sizes"][str(size)] = row
        print(f"size {size}: {json.dumps(row)}", flush=True)
    results["loadavg_end"] = os.getloadavg()
    print(f"raw, no cameras: {physics['steps_per_s']:.2f} steps/s; raw reset in place {physics['reset_s']:.2f} s, "
          f"hard {results['raw_hard_reset_s']:.2f} s; load average {results['loadavg_start']} -> {results['loadavg_end']}")
    print("\n| size | wrapper steps/s | raw loop, robosuite defaults | raw loop, fast render | wrapper x N total | "
          "wrapper reset s (incl. settle) | protocol h, 1 worker: full budgets / half |")
    print("|---|---|---|---|---|---|---|")
    for size, row in results["sizes"].items():
        w = row["wrapper"]
        par = row.get(f"wrapper_x{args.workers}_total_steps_per_s")
        print(f"| {size} | {w['steps_per_s']:.2f} | {row['raw']['steps_per_s']:.2f} | "
              f"{row['raw_fast_render']['steps_per_s']:.2f} | {'-' if par is None else f'{par:.2f} (N={args.workers})'} | "
              f"{w['reset_s']:.2f} | {protocol_hours(w['steps_per_s'], row['raw_fast_render']['reset_s']):.0f} / "
              f"{protocol_hours(w['steps_per_s'], row['raw_fast_render']['reset_s'], fraction=0.5):.0f} |")
    from geoalign_rl.atomic import atomic_write_text

    atomic_write_text(args.out, json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
