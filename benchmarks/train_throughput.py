"""Training throughput (samples/s of ``geoalign train``) of this tree against a baseline commit, side by side.

Each measurement is one real ``train_policy`` run (the ``geoalign train`` code path: sampler, color
jitter, loss, backward, AdamW) in its own process, with the tree under test first on ``PYTHONPATH``.
The baseline tree is a ``git worktree`` of ``--baseline`` under ``--work``. Runs of the two trees
alternate (baseline/now, then now/baseline on the next repeat, ...), so a machine whose load drifts
slows both alike; each run's rate is its steady state, the samples of the steps after ``--warmup``
over their wall time (from the trainer's own ``scalars/samples_per_s.csv``: step ``k`` was reached
``k * batch / rate_k`` seconds after the loop started), and the table gives the median over repeats.

The two trees train with the same seed, so the benchmark also compares their loss curves (the
largest relative difference over the steps of the first repeat): between two trees that differ only
by changes that claim to be exact, a difference at float round-off, not a different curve (commits
in between that change results, such as c38af6d..11f8065's normalization epsilon, show up here too).

The data: ``--demos`` (e.g. the main job's store) or, by default, a store built once in ``--work``
with the project's own commands (``geoalign demos collect --task aloha/transfer_cube --num 12
--cameras cam_high cam_right_wrist --image-size 112 --no-depth``, about 2 minutes) and its GEP
feature cache (``geoalign geometry cache``, random GEP weights as in the policy runs; minutes).

Configurations: ``rgb_only`` (no GEP), each frozen-GEP variant with the GEP features from the cache
(``cache``) and from the encoder run on every batch (``live``), and ``unfrozen_encoder`` (``live``).

Usage::

    python benchmarks/train_throughput.py --work /tmp/geoalign_tp                # everything, 3 repeats
    python benchmarks/train_throughput.py --work /tmp/geoalign_tp --variants rgb_only geoalign --gep cache
    python benchmarks/train_throughput.py --work /tmp/geoalign_tp --baseline HEAD~3 --threads 2

The last line reads ``min speedup over baseline: X.XX`` (the smallest now/baseline ratio).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The commit before the first training-throughput change (issue 20).
BASELINE = "c38af6d"
VARIANTS = ("rgb_only", "geoalign", "no_state_queries", "no_spatial_query", "no_post_training", "unfrozen_encoder")
FROZEN = ("geoalign", "no_state_queries", "no_spatial_query", "no_post_training")
STORE_CAMERAS = ("cam_high", "cam_right_wrist")


def configurations(variants: list[str], gep: str) -> list[tuple[str, str]]:
    """``(variant, gep_mode)`` pairs: ``-`` for rgb_only, ``cache``/``live`` for frozen GEP, ``live`` when unfrozen.

    >>> configurations(["rgb_only", "geoalign", "unfrozen_encoder"], "both")
    [('rgb_only', '-'), ('geoalign', 'cache'), ('geoalign', 'live'), ('unfrozen_encoder', 'live')]
    """
    out = []
    for v in variants:
        if v == "rgb_only":
            out.append((v, "-"))
        elif v in FROZEN:
            out += [(v, m) for m in ("cache", "live") if gep in (m, "both")]
        else:
            out.append((v, "live"))
    return out


def steady_rate(rates: list[tuple[int, float]], batch_size: int, warmup: int) -> float:
    """Samples/s over the steps after ``warmup``, from the trainer's cumulative ``(step, samples/s)`` rows.

    >>> steady_rate([(1, 10.0), (2, 16.0), (3, 20.0)], batch_size=10, warmup=1)  # steps at 1.0, 1.25, 1.5 s
    40.0
    """
    elapsed = {k: k * batch_size / r for k, r in rates}
    last = max(elapsed)
    return (last - warmup) * batch_size / (elapsed[last] - elapsed[warmup])


# -- one run, in a child process --------------------------------------------------------------------------------
def run_child(args: argparse.Namespace) -> None:
    """Trains ``args.variant`` for ``warmup + steps`` steps with the tree on ``PYTHONPATH``; prints one JSON line."""
    import torch

    torch.set_num_threads(args.threads)
    import geoalign_rl
    from geoalign_rl.training.behavior_cloning import train_policy
    from geoalign_rl.training.config import TrainConfig

    tree = Path(args.tree).resolve()
    if not Path(geoalign_rl.__file__).resolve().is_relative_to(tree):
        raise RuntimeError(f"imported {geoalign_rl.__file__}, not the tree under test {tree}")
    total = args.warmup + args.steps
    config = TrainConfig.from_preset("cpu", steps=total, log_every=1, ckpt_every=10 * total)
    with tempfile.TemporaryDirectory(prefix="train_throughput_") as run:
        t0 = time.perf_counter()
        # The cpu policy: the default of train_policy in both trees (the baseline's takes no resolved config).
        train_policy(args.demos, run, variant=args.variant, train_config=config,
                     feature_cache=args.feature_cache, show_progress=False)
        wall = time.perf_counter() - t0
        rates = [(int(float(s)), float(v)) for s, v in csv.reader(open(Path(run, "scalars", "samples_per_s.csv")))]
        losses = [float(v) for _, v in csv.reader(open(Path(run, "scalars", "loss.csv")))]
    print(json.dumps({"samples_per_s": steady_rate(rates, config.batch_size, args.warmup), "losses": losses,
                      "wall_s": wall, "threads": torch.get_num_threads()}))


def measure(tree: Path, variant: str, mode: str, args: argparse.Namespace, log: Path) -> dict:
    """One child run of ``variant`` on ``tree``; its stderr goes to ``log``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
           "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads), "GEOALIGN_PROGRESS": "0"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--tree", str(tree), "--variant", variant,
           "--demos", str(args.demos), "--steps", str(args.steps), "--warmup", str(args.warmup),
           "--threads", str(args.threads), *(["--feature-cache", str(args.feature_cache)] if mode == "cache" else [])]
    with open(log, "a") as err:
        err.write(f"\n=== {tree} {variant} {mode}\n")
        err.flush()
        out = subprocess.run(cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{variant} ({mode}) on {tree} failed (exit {out.returncode}): see {log}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- the data and the baseline tree -----------------------------------------------------------------------------
def geoalign(*argv: str) -> None:
    """Runs ``geoalign ARGV`` from this tree (raises on failure)."""
    subprocess.run([sys.executable, "-m", "geoalign_rl.cli", *argv], cwd=REPO, check=True,
                   env={**os.environ, "PYTHONPATH": str(REPO)})


def prepare_data(args: argparse.Namespace) -> None:
    """Sets ``args.demos`` and ``args.feature_cache``, building them in ``--work`` when not given."""
    if args.demos is None:
        args.demos = args.work / "store"
        if not (args.demos / "manifest.json").is_file() or _episodes(args.demos) < 12:
            print(f"collecting the benchmark store in {args.demos} ...", flush=True)
            geoalign("demos", "collect", "--task", "aloha/transfer_cube", "--num", "12", "--out", str(args.demos),
                     "--cameras", *STORE_CAMERAS, "--image-size", "112", "--no-depth")
    if args.feature_cache is None and args.gep in ("cache", "both") and any(v in FROZEN for v in args.variants):
        args.feature_cache = args.work / f"cache_{args.demos.resolve().name}"
        if not (args.feature_cache / "meta.json").is_file():
            print(f"building the GEP feature cache {args.feature_cache} ...", flush=True)
            sys.path.insert(0, str(REPO))
            from geoalign_rl.demos.store import DemoStore

            geoalign("geometry", "cache", "--demos", str(args.demos), "--out", str(args.feature_cache),
                     "--cameras", *DemoStore(args.demos).cameras, "--precision", "float32", "--batch-size", "32")


def _episodes(store: Path) -> int:
    return len(json.loads((store / "manifest.json").read_text()).get("episodes", []))


def baseline_tree(commit: str, work: Path) -> Path:
    """A detached ``git worktree`` of ``commit`` in ``work`` (made once, reused)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{commit}^{{commit}}"], check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = work / f"baseline_{sha[:10]}"
    if not (tree / "geoalign_rl" / "__init__.py").is_file():
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), sha], check=True)
    return tree


def machine() -> str:
    """CPU model, its SIMD/AMX flags, cores and load average."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model in ("", platform.machine()):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = [f for f in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16") if f in flags]
    load = " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return f"{model}; flags {' '.join(simd) or 'none of avx2/avx512/amx'}; {os.cpu_count()} cores; load average {load}"


# -- the report -------------------------------------------------------------------------------------------------
def loss_difference(a: list[float], b: list[float]) -> float:
    """Largest relative difference of two loss curves (``inf`` when their lengths differ)."""
    if len(a) != len(b):
        return float("inf")
    return max(abs(x - y) / max(abs(x), 1e-12) for x, y in zip(a, b))


def report(results: dict, configs: list[tuple[str, str]]) -> list[str]:
    lines = ["| variant | GEP | baseline samples/s | now samples/s | now / baseline | loss curves: max rel. diff |",
             "|---|---|---|---|---|---|"]
    for v, m in configs:
        base, now = (statistics.median(r["samples_per_s"] for r in results[(t, v, m)]) for t in ("base", "now"))
        diff = loss_difference(results[("base", v, m)][0]["losses"], results[("now", v, m)][0]["losses"])
        lines.append(f"| {v} | {m} | {base:.1f} | {now:.1f} | {now / base:.2f} | {diff:.1e} |")
    pairs = [v for v, m in configs if m == "cache" and (v, "live") in configs]
    if pairs:
        lines += ["", "| variant | cache / live, baseline | cache / live, now |", "|---|---|---|"]
        for v in pairs:
            ratio = [statistics.median(r["samples_per_s"] for r in results[(t, v, "cache")])
                     / statistics.median(r["samples_per_s"] for r in results[(t, v, "live")]) for t in ("base", "now")]
            lines.append(f"| {v} | {ratio[0]:.2f} | {ratio[1]:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"commit to compare with (default {BASELINE})")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geoalign_train_throughput",
                    help="where the store, the feature cache and the baseline worktree are built once and reused")
    ap.add_argument("--demos", type=Path, help="an existing store (default: build one in --work)")
    ap.add_argument("--feature-cache", type=Path, help="its GEP feature cache (default: build one in --work)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--gep", choices=("cache", "live", "both"), default="both",
                    help="frozen-GEP variants: features from the cache, from the encoder, or both (default)")
    ap.add_argument("--steps", type=int, default=12, help="timed steps per run (default 12)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first (default 3)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per tree and configuration (default 3)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads in every run (default 1)")
    ap.add_argument("--json", type=Path, help="also write every run's result here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        run_child(args)
        return
    args.work = args.work.resolve()  # the runs start in each tree's root: every path absolute
    args.work.mkdir(parents=True, exist_ok=True)
    args.demos, args.feature_cache = (p if p is None else p.resolve() for p in (args.demos, args.feature_cache))
    prepare_data(args)
    trees = {"base": baseline_tree(args.baseline, args.work), "now": REPO}
    configs = configurations(args.variants, args.gep)
    log = args.work / "runs.log"
    print(f"machine: {machine()}")
    print(f"torch threads per run: {args.threads}; {args.warmup} warm-up + {args.steps} timed steps of batch 32; "
          f"{args.repeats} repeats; store {args.demos}; feature cache {args.feature_cache}")
    print(f"baseline {args.baseline} = {trees['base']}; now = {REPO} (uncommitted changes included)", flush=True)
    results: dict = {}
    for r in range(args.repeats):
        for i, (v, m) in enumerate(configs):
            order = ("base", "now") if (r + i) % 2 == 0 else ("now", "base")
            for t in order:
                res = measure(trees[t], v, m, args, log)
                results.setdefault((t, v, m), []).append(res)
                print(f"  repeat {r + 1}: {v:<17} {m:<5} {t:<4} {res['samples_per_s']:6.1f} samples/s", flush=True)
    lines = report(results, configs)
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps({"|".join(k): v for k, v in results.items()}, indent=1))
    speedups = [statistics.median(x["samples_per_s"] for x in results[("now", v, m)])
                / statistics.median(x["samples_per_s"] for x in results[("base", v, m)]) for v, m in configs]
    print(f"min speedup over baseline: {min(speedups):.2f}")


if __name__ == "__main__":
    main()
