"""Demonstration store speed: episode commits, chunked training batches, TorchRL slice sampling.

Builds a synthetic store shaped like a ManiSkill suite dataset (2 cameras at 128 x 128 with depth
and calibration, 16-D state, 7-D actions, 100-step episodes), then times, interleaved in one run:

* commit: ``DemoWriter.add_episode`` of one episode (append, fsync, sha256, manifest replace);
* chunks: ``ActionChunkSampler.sample(64)`` (64 observations + 16-step chunks and pad masks);
* chunks (RGB + state only): the same without depth/calibration (``obs_keys``);
* slices: ``DemoStore.replay_buffer(64 * 16, slice_len=16).sample()``, i.e. TorchRL's
  ``SliceSampler`` reading all 16 frames of each of 64 windows (what chunking through full slices costs);

    python benchmarks/demo_store.py --out benchmarks/demo_store.md
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.demos import ActionChunkSampler, DemoStore, DemoWriter

CAMERAS = ("base_camera", "hand_camera")


def episode(length: int, size: int, generator: torch.Generator) -> TensorDict:
    td = TensorDict({keys.STATE: torch.randn(length, 16, generator=generator),
                     keys.ACTION: torch.randn(length, 7, generator=generator),
                     ("next", keys.DONE): torch.arange(length).eq(length - 1).unsqueeze(-1),
                     ("next", keys.SUCCESS): torch.arange(length).eq(length - 1).unsqueeze(-1)}, batch_size=[length])
    for cam in CAMERAS:
        td.set(keys.image_key(cam), torch.randint(0, 256, (length, 3, size, size), dtype=torch.uint8, generator=generator))
        td.set(keys.depth_key(cam), torch.rand(length, size, size, generator=generator))
        td.set(keys.intrinsic_key(cam), torch.eye(3).expand(length, 3, 3).clone())
        td.set(keys.extrinsic_key(cam), torch.eye(4).expand(length, 4, 4).clone())
    return td


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--length", type=int, default=100)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", type=Path, default=Path("benchmarks/demo_store.md"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    with tempfile.TemporaryDirectory() as root:
        commit = []
        with DemoWriter(root) as w:
            for i in range(args.episodes):
                ep = episode(args.length, args.size, g)
                t0 = time.perf_counter()
                w.add_episode(ep, task="bench/synthetic", seed=i, success=True, instruction="bench")
                commit.append((time.perf_counter() - t0) * 1000)
        store = DemoStore(root)
        mb = sum(f.stat().st_size for f in Path(root, "frames").rglob("*.bin")) / 2**20
        chunks = ActionChunkSampler(store, batch_size=args.batch, seed=0)
        rgb = ActionChunkSampler(store, batch_size=args.batch, seed=0,
                                 obs_keys=[keys.image_key(c) for c in CAMERAS] + [keys.STATE])
        rb = store.replay_buffer(batch_size=args.batch * 16, slice_len=16)
        results = {name: [] for name in ("chunks", "rgb", "slices")}
        for _ in range(3):  # interleaved rounds, medians of all
            results["chunks"].append(median_ms(chunks.sample, args.repeats))
            results["rgb"].append(median_ms(rgb.sample, args.repeats))
            results["slices"].append(median_ms(rb.sample, args.repeats))
        med = {k: statistics.median(v) for k, v in results.items()}
    lines = [
        "# Demonstration store speed",
        "",
        f"Command: `python benchmarks/demo_store.py` (episodes={args.episodes}, length={args.length}, "
        f"2 cameras at {args.size}x{args.size} + depth + calibration, batch={args.batch}, horizon 16, "
        f"{args.repeats} repeats x 3 interleaved rounds, medians; torch threads 1).  ",
        f"Machine: {platform.machine()}, {platform.system()}, Python {sys.version.split()[0]}, torch "
        f"{torch.__version__}; shared 2-core CPU under load from other jobs, so ratios matter more than ms.  ",
        f"Store: {store.num_frames} frames, {mb:.0f} MiB on disk (page cache warm after writing).",
        "",
        "| Operation | Median ms |",
        "|---|---|",
        f"| commit one {args.length}-step episode (append + fsync + sha256 + manifest) | {statistics.median(commit):.1f} |",
        f"| `ActionChunkSampler.sample({args.batch})`, all observation keys | {med['chunks']:.1f} |",
        f"| same, RGB + state only (`obs_keys`) | {med['rgb']:.1f} |",
        f"| `SliceSampler` replay buffer, {args.batch} slices x 16 frames, all keys | {med['slices']:.1f} |",
        "",
        f"Chunked batches vs full slices: {med['slices'] / med['chunks']:.1f}x faster "
        "(one observation per sample instead of 16).",
    ]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
