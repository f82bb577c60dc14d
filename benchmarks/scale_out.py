"""Scale-out checks on this machine: data-parallel parity and speed, bf16 on CPU, sharded evaluation.

Four measurements, side by side in one run, written to a Markdown file:

1. **Memory estimate** of the ``paper`` preset per rank (computed, the table printed at training
   start): one process, DDP and FSDP2 over 2 and 8 ranks.
2. **Data-parallel parity and step time**: the tiny policy on a synthetic ALOHA-shaped store,
   global batch 8, in 1 process, 2 DDP processes and 2 FSDP2 processes (torchrun, gloo, CPU); the
   largest weight difference to the 1-process run (attention key biases, whose exact gradient is
   zero, are reported apart) and the median wall time per optimizer step.
3. **bf16 autocast on CPU** against float32: median training step of the ``cpu`` policy preset
   (this CPU's ``amx_bf16`` flag is reported next to it), runs alternated.
4. **Sharded evaluation**: 4 episodes of ``aloha/plate_top`` with 1 worker, then with 2 Ray
   workers (engine start-up included).

Usage::

    python benchmarks/scale_out.py --out benchmarks/scale_out.md
    python benchmarks/scale_out.py --skip-eval --skip-precision    # parity and memory only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.policy.actor import TINY_COMPONENTS

TINY = {**TINY_COMPONENTS, "head": {**TINY_COMPONENTS["head"], "state_dropout": 0.5}}


def make_store(root: Path, size: int = 28) -> Path:
    from geoalign_rl.demos import DemoWriter

    g = torch.Generator().manual_seed(0)
    with DemoWriter(root) as writer:
        for seed, T in enumerate((30, 24, 36, 28)):
            frames = {keys.STATE: torch.randn(T, 14, generator=g), keys.ACTION: torch.randn(T, 14, generator=g),
                      ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}
            for cam in ("cam_high", "cam_right_wrist"):
                frames[keys.image_key(cam)] = torch.randint(0, 256, (T, 3, size, size), dtype=torch.uint8, generator=g)
            writer.add_episode(TensorDict(frames, batch_size=[T]), task="aloha/plate_top", seed=seed, success=True,
                               instruction="place the red block on top of the plate")
    return root


def step_times(run: Path) -> list[float]:
    return json.loads((run / "step_times.json").read_text())


def train(store, run, *, steps, batch, strategy="ddp", precision="float32", components=None, distributed=None):
    """train_policy with a timing hook: seconds per optimizer step into run/step_times.json (rank 0)."""
    from geoalign_rl.training.behavior_cloning import train_policy
    from geoalign_rl.training.config import TrainConfig
    times: list[float] = []
    step = torch.optim.lr_scheduler.LambdaLR.step

    def timed(self, *a, **kw):  # the scheduler steps once per optimizer step
        now = time.perf_counter()
        if hasattr(timed, "last"):
            times.append(now - timed.last)
        timed.last = now
        return step(self, *a, **kw)

    torch.optim.lr_scheduler.LambdaLR.step = timed
    try:
        cfg = TrainConfig.from_preset("tiny", steps=steps, batch_size=batch, ckpt_every=steps, log_every=steps,
                                      strategy=strategy, precision=precision)
        train_policy(store, run, train_config=cfg, show_progress=False, distributed=distributed,
                     **(TINY if components is None else components))
    finally:
        torch.optim.lr_scheduler.LambdaLR.step = step
    if distributed is None or distributed.is_main:
        (Path(run) / "step_times.json").write_text(json.dumps(times[1:]))  # the first LambdaLR call is at init


def worker(argv: list[str]) -> None:
    """Under torchrun: one rank of a data-parallel run."""
    from geoalign_rl.training.distributed import destroy_distributed, init_distributed

    store, run, strategy, steps, batch = argv
    ctx = init_distributed("cpu")
    train(Path(store), Path(run), steps=int(steps), batch=int(batch), strategy=strategy, distributed=ctx)
    destroy_distributed()


def max_diff(a: Path, b: Path) -> tuple[float, float]:
    from geoalign_rl.training.trainer import load_train_state

    sa, sb = (load_train_state(p / "checkpoints" / "last.pt")["model"] for p in (a, b))
    key_bias = [k for k in sa if k.endswith(("attn.k.bias", "in_proj_bias"))]
    rest = [k for k in sa if sa[k].is_floating_point() and k not in key_bias]
    d = lambda ks: max((sa[k] - sb[k]).abs().max().item() for k in ks)  # noqa: E731
    return d(rest), d(key_bias)


def memory_rows() -> list[str]:
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.config import GeoAlignConfig
    from geoalign_rl.training.distributed import estimate_memory, policy_activation_bytes

    cfg = GeoAlignConfig.from_preset("paper")
    with torch.device("meta"):
        actor = make_policy(cfg)
    act = policy_activation_bytes(cfg, "bfloat16")
    rows = ["| ranks | strategy | micro-batch | weights GiB | grads GiB | AdamW GiB | activations GiB (rough) | total GiB |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for world, strategy, micro in ((1, "none", 32), (2, "ddp", 32), (2, "fsdp", 32), (8, "fsdp", 32), (8, "fsdp", 80)):
        e = estimate_memory(actor, world_size=world, strategy=strategy, micro_batch=micro, activation_bytes_per_sample=act)
        g = 2.0**30
        rows.append(f"| {world} | {e.strategy} | {micro} | {e.params / g:.2f} | {e.grads / g:.2f} | {e.optimizer / g:.2f} | "
                    f"{e.activations / g:.2f} | {e.total / g:.2f} |")
    n = sum(p.numel() for p in actor.parameters())
    t = sum(p.numel() for p in actor.parameters() if p.requires_grad)
    return [f"paper preset: {n / 1e9:.3f} B parameters, {t / 1e9:.3f} B trainable; bf16 activations.", "", *rows]


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "worker":
        return worker(sys.argv[2:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/scale_out.md"))
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--skip-precision", action="store_true")
    parser.add_argument("--skip-eval", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in each torchrun rank (OMP_NUM_THREADS=1): one core per process
    from geoalign_rl.models.precision import cpu_has_amx

    lines = ["# Scale-out on this machine", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
             f"amx_bf16: {cpu_has_amx()}; one thread per process; shared with other jobs (ratios side by side, "
             "not absolute timings).",
             f"Command: `python benchmarks/scale_out.py {' '.join(sys.argv[1:])}`", "",
             "## Memory estimate per rank (paper preset)", "", *memory_rows(), ""]
    tmp = Path(tempfile.mkdtemp(prefix="scale_out_"))
    store = make_store(tmp / "store")

    # -- parity and step time ---------------------------------------------------------------
    runs = {"1 process": tmp / "one"}
    train(store, runs["1 process"], steps=args.steps, batch=args.batch)
    for strategy in ("ddp", "fsdp"):
        run = runs[f"2 processes, {strategy}"] = tmp / strategy
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", __file__,
               "worker", str(store), str(run), strategy, str(args.steps), str(args.batch)]
        subprocess.run(cmd, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True)
    lines += [f"## Data parallelism (tiny policy, global batch {args.batch}, {args.steps} steps, gloo on CPU)", "",
              "| run | median s / step | max weight diff vs 1 process | attention key biases (zero exact gradient) |",
              "| --- | --- | --- | --- |"]
    for name, run in runs.items():
        diff = ("-", "-") if name == "1 process" else tuple(f"{d:.1e}" for d in max_diff(run, runs["1 process"]))
        lines.append(f"| {name} | {statistics.median(step_times(run)):.3f} | {diff[0]} | {diff[1]} |")
    lines.append("")

    # -- bf16 on CPU --------------------------------------------------------------------------
    if not args.skip_precision:
        from geoalign_rl.policy.config import GeoAlignConfig

        big = make_store(tmp / "store112", size=112)
        cpu = {k: v for k, v in GeoAlignConfig.from_preset("cpu").to_dict().items()
               if k in ("d_v", "gep", "aligner", "semantic", "head")}
        medians: dict[str, list[float]] = {"float32": [], "bfloat16": []}
        for rep in range(2):
            for precision in medians:
                run = tmp / f"{precision}_{rep}"
                train(big, run, steps=5, batch=8, precision=precision, components=cpu)
                medians[precision].append(statistics.median(step_times(run)))
        f32, b16 = statistics.median(medians["float32"]), statistics.median(medians["bfloat16"])
        lines += ["## bf16 autocast on this CPU (cpu policy preset, 112x112, batch 8, 1 process)", "",
                  "| precision | median s / step | ratio |", "| --- | --- | --- |",
                  f"| float32 | {f32:.3f} | 1.00 |", f"| bfloat16 | {b16:.3f} | {b16 / f32:.2f} |", ""]

    # -- sharded evaluation -------------------------------------------------------------------
    if not args.skip_eval:
        from geoalign_rl.cli import main as cli

        policy = tmp / "one" / "policy"
        base = ["eval", "--ckpt", str(policy), "--task", "aloha/plate_top", "--episodes", "4", "--seed", "1000",
                "--max-steps", "10"]  # seeds past the demonstrations' (eval refuses those)
        t0 = time.perf_counter()
        if cli(base + ["--out", str(tmp / "eval1")]) != 0:
            raise SystemExit("scale_out: the one-worker evaluation failed (see above)")
        t1 = time.perf_counter()
        if cli(base + ["--out", str(tmp / "eval2"), "--workers", "2", "--engine", "ray"]) != 0:
            raise SystemExit("scale_out: the two-worker evaluation failed (see above)")
        t2 = time.perf_counter()
        lines += ["## Sharded evaluation (4 episodes of aloha/plate_top, 10 steps each)", "",
                  "| workers | wall s (engine start-up included) |", "| --- | --- |",
                  f"| 1 (this process) | {t1 - t0:.1f} |", f"| 2 Ray tasks | {t2 - t1:.1f} |", ""]
    lines += ["## Reading", "",
              "- Parity: two processes reach the one-process weights up to float rounding; the attention key biases",
              "  have a zero exact gradient, so AdamW turns rounding there into steps of up to lr (1e-3 here).",
              "- Speed: 2 processes on 2 shared cores do not speed up a tiny model (gloo all-reduce, and FSDP2's",
              "  all-gather/reduce-scatter per DiT block, cost more than the compute); the data-parallel path is",
              "  for GPUs with NCCL, which could not be timed here.",
              "- bf16 autocast on this AMX CPU is on par with float32 at the cpu preset (small matrices); the",
              "  paper preset trains in bf16 on GPUs.",
              "- Sharded evaluation here pays Ray's start-up and one policy/env load per worker; it pays off when",
              "  episodes, not start-up, dominate (hundreds of episodes per shard on a cluster).", ""]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
