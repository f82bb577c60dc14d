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

**Evaluation** (``--eval``): evaluation episodes per minute of ``geoalign eval`` (``run_evaluation`` of an
``EvaluationJob``, one child process per measurement, report off) instead of training samples/s. The
checkpoint is a freshly initialised policy of ``--preset`` (cpu: ``cam_high`` and ``cam_right_wrist``
at 112x112) and variant, saved once in ``--work`` by this tree (an untrained policy fails every task, so
episodes run their task's budget: the speed is what is measured); every mode evaluates it on the same
tasks and seeds. Modes: ``base`` (the baseline tree, its one-env path), ``envs`` (this tree,
``--num-envs N``), ``frames`` (this tree, ``--skip-unread-frames``) and ``now`` (both). Their order
alternates between repeats; the rate of a run is its episodes over the wall time of the whole job (policy
load, env and worker start-up included, as a user waits for them), and the table gives the median over
repeats and whether every episode's (seed, success, steps, return) equals the baseline's. Each tree is
imported from a folder of links (``geoalign_rl`` with ``envs/`` and ``tasks/`` inside, as an install lays
them out), so the editable install of another checkout cannot lend it its envs or tasks::

    python benchmarks/train_throughput.py --eval --work /tmp/geoalign_tp            # 3 ALOHA geometry tasks
    python benchmarks/train_throughput.py --eval --work /tmp/geoalign_tp --num-envs 4 --modes base now
    python benchmarks/train_throughput.py --eval --quick --work /tmp/geoalign_tp    # a smoke run (tiny policy)

Its last line reads ``min speedup over baseline: X.XX`` too (the smallest now/base ratio over tasks).
"""

from __future__ import annotations

import argparse
import csv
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

REPO = Path(__file__).resolve().parents[1]
# The commit before the first training-throughput change (issue 20).
BASELINE = "c38af6d"
VARIANTS = ("rgb_only", "geoalign", "no_state_queries", "no_spatial_query", "no_post_training", "unfrozen_encoder")
FROZEN = ("geoalign", "no_state_queries", "no_spatial_query", "no_post_training")
STORE_CAMERAS = ("cam_high", "cam_right_wrist")
# --eval: the commit before `geoalign eval --num-envs` (issue 20), and what is evaluated by default.
EVAL_BASELINE = "19f91c4"
EVAL_TASKS = ("aloha/clear_tape", "aloha/transparent_bottle", "aloha/plate_top")  # of the aloha_geometry suite
EVAL_MODES = ("base", "envs", "frames", "now")
# --eval --quick: a smoke run of every mode in about a minute
QUICK = {"tasks": ["aloha/transfer_cube"], "episodes": 3, "max_steps": 6, "preset": "tiny", "variants": ["rgb_only"],
         "repeats": 1}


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


def child_run(tree: Path, path: Path, argv: list[str], threads: int | None, log: Path, label: str) -> list[str]:
    """Runs this script as ``--child --tree TREE [--threads N] ARGV`` in ``tree``, ``path`` first on
    ``PYTHONPATH`` (and ``threads`` OpenMP/MKL threads, if given); its stderr goes to ``log``, its stdout lines back."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
           "GEOALIGN_PROGRESS": "0"}
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--tree", str(tree),
           *(["--threads", str(threads)] if threads else []), *argv]
    with open(log, "a") as err:
        err.write(f"\n=== {label}\n")
        err.flush()
        out = subprocess.run(cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{label} failed (exit {out.returncode}): see {log}")
    return out.stdout.strip().splitlines()


def measure(tree: Path, variant: str, mode: str, args: argparse.Namespace, log: Path) -> dict:
    """One child run of ``variant`` on ``tree``; its stderr goes to ``log``."""
    argv = ["--variant", variant, "--demos", str(args.demos), "--steps", str(args.steps), "--warmup", str(args.warmup),
            *(["--feature-cache", str(args.feature_cache)] if mode == "cache" else [])]
    return json.loads(child_run(tree, tree, argv, args.threads, log, f"{tree} {variant} {mode}")[-1])


# -- evaluation: one run, in a child process ---------------------------------------------------------------------
def mode_fields(mode: str, num_envs: int) -> dict:
    """The ``EvaluationJob`` fields of ``mode`` on top of the shared ones (``base``: none, the old path).

    >>> mode_fields("base", 2), mode_fields("now", 2)
    ({}, {'num_envs': 2, 'skip_unread_frames': True})
    """
    return {"base": {}, "envs": {"num_envs": num_envs}, "frames": {"skip_unread_frames": True},
            "now": {"num_envs": num_envs, "skip_unread_frames": True}}[mode]


def _check_tree(tree: Path) -> None:
    """Raises unless the package, its tasks and its envs were all imported from ``tree``."""
    import geoalign_rl
    import geoalign_rl.envs.mujoco
    import geoalign_rl.tasks.make

    for module in (geoalign_rl, geoalign_rl.tasks.make, geoalign_rl.envs.mujoco):
        if not Path(module.__file__).resolve().is_relative_to(tree):
            raise RuntimeError(f"imported {module.__file__}, not the tree under test {tree}")


def run_eval_child(args: argparse.Namespace) -> None:
    """Runs ``EvaluationJob(**args.job)`` into a temporary folder; prints its rate and records as one JSON line."""
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from geoalign_rl.evaluation_job import EvaluationJob, run_evaluation
    from geoalign_rl.reporting.episode_log import EpisodeLog

    _check_tree(Path(args.tree).resolve())
    with tempfile.TemporaryDirectory(prefix="eval_throughput_") as out:
        job = EvaluationJob(out=out, **json.loads(args.job))
        t0 = time.perf_counter()
        run_evaluation(job, report=False)
        wall = time.perf_counter() - t0
        records = sorted(EpisodeLog(job.log_path).records(), key=lambda r: (r["task"], r["seed"]))
    print(json.dumps({"episodes_per_min": 60 * len(records) / wall, "wall_s": wall, "threads": torch.get_num_threads(),
                      "records": [[r["seed"], r["success"], r["steps"], r["episode_return"]] for r in records]}))


def make_eval_checkpoint(args: argparse.Namespace) -> None:
    """Saves a freshly initialised ``args.preset`` policy of ``args.variant`` for the ALOHA tasks at ``args.out``."""
    import torch

    from geoalign_rl.envs.aloha import ALOHA_CAMERAS
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.checkpoint import save_policy
    from geoalign_rl.policy.config import GeoAlignConfig
    from geoalign_rl.tasks import make_env

    _check_tree(Path(args.tree).resolve())
    preset = GeoAlignConfig.from_preset(args.preset)
    cameras = preset.camera_names if set(preset.camera_names) <= set(ALOHA_CAMERAS) else ("cam_high",)  # tiny: toy names
    probe = make_env(args.tasks[0], cameras=cameras, image_size=preset.image_size, max_episode_steps=1)
    config = GeoAlignConfig.for_env(probe, args.preset, variant=args.variant)
    probe.close()
    torch.manual_seed(0)
    save_policy(make_policy(config).eval(), args.out)


def tree_package(tree: Path, folder: Path) -> Path:
    """``folder``, holding ``geoalign_rl`` as an install lays it out: links to ``tree``'s package files, with
    ``envs`` and ``tasks`` inside. Put on ``PYTHONPATH``, it imports all three from ``tree``."""
    package = folder / "geoalign_rl"
    if folder.exists():
        shutil.rmtree(folder)
    package.mkdir(parents=True)
    for entry in (tree / "geoalign_rl").iterdir():
        if entry.name != "__pycache__":
            (package / entry.name).symlink_to(entry)
    for sub in ("envs", "tasks"):
        if not (package / sub).exists():
            (package / sub).symlink_to(tree / sub)
    return folder


def eval_child(role: str, tree: Path, argv: list[str], args: argparse.Namespace, log: Path) -> dict | None:
    """Runs this script's child ``argv`` on ``tree`` (imported through :func:`tree_package`); its last JSON line."""
    path = tree_package(tree, args.work / f"package_{role}")
    lines = child_run(tree, path, argv, args.threads, log, f"{role} {tree} {' '.join(argv)}")
    return json.loads(lines[-1]) if lines else None


def eval_report(results: dict, rows: list[tuple[str, str]], modes: list[str]) -> list[str]:
    """The table: median episodes/min per (variant, task, mode), its ratio to ``base``, and whether the records match.

    >>> r = {("v", "t", "base"): [{"episodes_per_min": 2.0, "records": [[0, False, 9, 0.5]]}] * 2,
    ...      ("v", "t", "now"): [{"episodes_per_min": 5.0, "records": [[0, False, 9, 0.5]]}] * 2}
    >>> eval_report(r, [("v", "t")], ["base", "now"])[2:]
    ['| v | t | base | 2.00 | 1.00 | 1/1 |', '| v | t | now | 5.00 | 2.50 | 1/1 |']
    """
    lines = ["| variant | task | mode | episodes/min | / base | records equal to base |", "|---|---|---|---|---|---|"]
    for v, task in rows:
        base = statistics.median(x["episodes_per_min"] for x in results[(v, task, "base")])
        reference = results[(v, task, "base")][0]["records"]
        for m in modes:
            runs = results[(v, task, m)]
            rate = statistics.median(x["episodes_per_min"] for x in runs)
            same = sum(a == b for a, b in zip(runs[0]["records"], reference))
            lines.append(f"| {v} | {task} | {m} | {rate:.2f} | {rate / base:.2f} | {same}/{len(reference)} |")
    return lines


def main_eval(args: argparse.Namespace) -> None:
    """``--eval``: episodes per minute of each mode on each task, interleaved; the table; the min speedup."""
    given = {"tasks": args.eval_tasks, "episodes": args.eval_episodes, "max_steps": args.eval_max_steps,
             "preset": args.eval_preset, "variants": args.variants, "repeats": args.repeats}
    defaults = QUICK if args.quick else {"tasks": list(EVAL_TASKS), "episodes": 6, "max_steps": None, "preset": "cpu",
                                         "variants": ["geoalign"], "repeats": 2}
    chosen = {k: defaults[k] if v is None else v for k, v in given.items()}  # --quick fills in what was not given
    tasks, episodes, max_steps = chosen["tasks"], chosen["episodes"], chosen["max_steps"]
    preset, variants, repeats = chosen["preset"], chosen["variants"], chosen["repeats"]
    modes = list(dict.fromkeys(["base", *args.modes]))  # the baseline is always measured: the ratios need it
    if args.baseline_tree is not None:
        base_tree = args.baseline_tree.resolve()
        base_name = f"{base_tree} (as it is)"
    else:
        commit = args.baseline or EVAL_BASELINE
        base_tree, base_name = baseline_tree(commit, args.work), commit
    log = args.work / "eval_runs.log"
    checkpoints = {}
    for v in variants:
        checkpoints[v] = args.work / f"eval_policy_{preset}_{v}"
        if not (checkpoints[v] / "config.json").is_file():
            print(f"saving a fresh {preset} {v} policy to {checkpoints[v]} ...", flush=True)
            # made by the baseline tree: the newer tree reads an older config (GeoAlignConfig.ADDED_FIELDS), an
            # older tree refuses the fields added since
            eval_child("base", base_tree, ["--make-checkpoint", "--preset", preset, "--variant", v, "--tasks", tasks[0],
                                           "--out", str(checkpoints[v])], args, log)
    print(f"machine: {machine()}")
    print(f"torch threads per run: {args.threads or 'torch default'}; {episodes} episodes (seeds {args.seed}..) per task, "
          f"max steps {max_steps or 'the task budget'}; {repeats} repeats; modes {', '.join(modes)} "
          f"(envs/now: --num-envs {args.num_envs})")
    print(f"baseline {base_name} = {base_tree}; now = {REPO} (uncommitted changes included)", flush=True)
    results: dict = {}
    rows = [(v, t) for v in variants for t in tasks]
    for r in range(repeats):
        for i, (v, task) in enumerate(rows):
            for m in (modes if (r + i) % 2 == 0 else modes[::-1]):
                fields = {"tasks": [task], "checkpoint": str(checkpoints[v]), "episodes": episodes, "seed": args.seed,
                          "max_steps": max_steps, **mode_fields(m, args.num_envs)}
                tree = base_tree if m == "base" else REPO
                res = eval_child("base" if m == "base" else "now", tree, ["--eval", "--job", json.dumps(fields)], args, log)
                results.setdefault((v, task, m), []).append(res)
                print(f"  repeat {r + 1}: {v:<9} {task:<26} {m:<6} {res['episodes_per_min']:7.2f} episodes/min "
                      f"({res['wall_s']:.0f} s, {res['threads']} torch threads)", flush=True)
    print("\n".join(eval_report(results, rows, modes)))
    if args.json:
        args.json.write_text(json.dumps({"|".join(k): v for k, v in results.items()}, indent=1))
    last = modes[-1] if "now" not in modes else "now"
    speedups = [statistics.median(x["episodes_per_min"] for x in results[(v, t, last)])
                / statistics.median(x["episodes_per_min"] for x in results[(v, t, "base")]) for v, t in rows]
    print(f"min speedup over baseline: {min(speedups):.2f}")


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
    ap.add_argument("--baseline", help=f"commit to compare with (default {BASELINE}; --eval: {EVAL_BASELINE})")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "geoalign_train_throughput",
                    help="where the store, the feature cache and the baseline worktree are built once and reused")
    ap.add_argument("--demos", type=Path, help="an existing store (default: build one in --work)")
    ap.add_argument("--feature-cache", type=Path, help="its GEP feature cache (default: build one in --work)")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, help="policy variants (default: all six; --eval: geoalign)")
    ap.add_argument("--gep", choices=("cache", "live", "both"), default="both",
                    help="frozen-GEP variants: features from the cache, from the encoder, or both (default)")
    ap.add_argument("--steps", type=int, default=12, help="timed steps per run (default 12)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first (default 3)")
    ap.add_argument("--repeats", type=int, help="runs per tree and configuration (default 3; --eval: 2)")
    ap.add_argument("--threads", type=int, help="torch threads in every run (default 1; --eval: torch's default, "
                    "as geoalign eval runs)")
    ap.add_argument("--json", type=Path, help="also write every run's result here")
    ev = ap.add_argument_group("evaluation (--eval)")
    ev.add_argument("--eval", action="store_true", help="time evaluation episodes per minute instead of training")
    ev.add_argument("--quick", action="store_true", help="a smoke run: tiny rgb_only policy on aloha/transfer_cube "
                    "(cam_high at 28x28), 3 episodes of 6 steps, 1 repeat")
    ev.add_argument("--baseline-tree", type=Path, help="an existing checkout as the baseline instead of a worktree "
                    "of --baseline")
    ev.add_argument("--tasks", dest="eval_tasks", nargs="+", help=f"ALOHA task ids (default {' '.join(EVAL_TASKS)})")
    ev.add_argument("--episodes", dest="eval_episodes", type=int, help="episodes per task and run (default 6)")
    ev.add_argument("--max-steps", dest="eval_max_steps", type=int, help="cap on steps per episode (default: the "
                    "task's budget)")
    ev.add_argument("--preset", dest="eval_preset", choices=("cpu", "tiny"), help="policy preset (default cpu)")
    ev.add_argument("--num-envs", type=int, default=2, help="--num-envs of the envs and now modes (default 2)")
    ev.add_argument("--modes", nargs="+", choices=EVAL_MODES, default=list(EVAL_MODES),
                    help="what to time (default all: base envs frames now; base is always run)")
    ev.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    ap.add_argument("--job", help=argparse.SUPPRESS)
    ap.add_argument("--make-checkpoint", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        if args.make_checkpoint:
            args.preset, args.tasks = args.eval_preset, args.eval_tasks
            make_eval_checkpoint(args)
        elif args.eval:
            run_eval_child(args)
        else:
            args.threads = args.threads or 1
            run_child(args)
        return
    args.work = args.work.resolve()  # the runs start in each tree's root: every path absolute
    args.work.mkdir(parents=True, exist_ok=True)
    if args.eval:
        main_eval(args)
        return
    args.baseline, args.threads = args.baseline or BASELINE, args.threads or 1
    args.variants, args.repeats = args.variants or list(VARIANTS), args.repeats or 3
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
