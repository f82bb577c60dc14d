"""The controlled ablation (``geoalign ablate``): six variants, one protocol, the paper's tables.

Only the variant differs between the six runs. They share the demonstrations, GEP post-training
run, training preset, steps, batch, augmentation and seed. Every run is evaluated from its last
checkpoint, on the same evaluation seeds of every task, through the same collector. The stages
all live under one output directory, and each one resumes when the command is rerun:

    OUT/demos/            one multi-task store, the paper's data regime (40/40/40 + 10 x 5)
    OUT/rgbd/, OUT/gep/   robot-domain RGB-D frames; SiLog post-training (before.pth, post_trained.pth)
    OUT/cache/<weights>/  GEP feature caches of the store (frozen variants read them)
    OUT/runs/<variant>/   resumable training runs; runs/<variant>/policy is the evaluated checkpoint
    OUT/eval/episodes.<variant>.jsonl   append-only episode logs
    OUT/eval/latency.<variant>.json     its timed chunk predictions (ms) for the runtime table
    OUT/fingerprints.json sha256 of the demonstrations and of both GEP weight sets the variants used
    OUT/RESULTS.md        ablation table, runtime table, depth table, settings and wall times
                          (rewritten after every variant, so it shows the run so far)

A variant whose episode log holds every evaluation episode and whose latencies are recorded is
finished: a rerun neither retrains nor re-evaluates it, even without its checkpoints. So the
small files (``ablation.json``, ``fingerprints.json``, ``timings.json`` and the finished variants'
``eval/`` files) are enough to carry a long run to another machine: copy them into a new ``OUT``
and rerun the same command. The demonstrations and the GEP stage are then rebuilt, and the rerun
refuses to go on if their fingerprints differ from the ones the finished variants were trained on,
or if an unfinished variant's partial log arrived without the checkpoint that wrote it.

There is one known difference from "only the variant differs". The frozen variants read cached GEP
features, which were computed from frames without color jitter. ``rgb_only`` has no GEP input, and
``unfrozen_encoder`` runs its GEP on the jittered frames. The semantic path sees jittered frames in
every variant. ``use_feature_cache=False`` removes the difference, at the cost of running the
encoder at every training step.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.progress import get_logger
from geoalign_rl.run_dir import pin_settings

if TYPE_CHECKING:
    from geoalign_rl.evaluation_job import EvaluationJob

__all__ = ["AblationConfig", "run_ablation", "PAPER_ORDER", "RUN_ORDER", "LABELS"]

log = get_logger(__name__)

# Rows of the paper's ablation table (Table "LIBERO ablations"), in its order.
PAPER_ORDER = ("rgb_only", "no_post_training", "no_spatial_query", "no_state_queries", "unfrozen_encoder", "geoalign")
# Order the runs are made in: the main comparison (RGB-only vs GeoAlign) first, the slowest
# (the unfrozen encoder trains the GEP backbone) last.
RUN_ORDER = ("rgb_only", "geoalign", "no_state_queries", "no_spatial_query", "no_post_training", "unfrozen_encoder")
LABELS = {
    "rgb_only": "RGB-only backbone",
    "no_post_training": "w/o post-training",
    "no_spatial_query": "w/o spatial querying",
    "no_state_queries": "w/o state queries",
    "unfrozen_encoder": "w/ unfrozen encoder",
    "geoalign": "GeoAlign",
}


@dataclass
class AblationConfig(PresetConfig):
    """What the ablation trains and evaluates (everything but the variant is shared)."""

    # Tasks and variants.
    suite: str = "aloha_geometry"  # a suite of geoalign_rl.tasks.registry.suite_tasks
    tasks: tuple[str, ...] | None = None  # a subset of the suite's tasks (None: all of them)
    variants: tuple[str, ...] = RUN_ORDER  # run order; the tables use the paper's order
    # Demonstrations: the paper's data regime, or the same count for every task.
    regime: str | None = "paper"
    num_demos: int | None = None
    demo_seed: int = 0
    cameras: tuple[str, ...] = ("cam_high", "cam_right_wrist")
    image_size: int = 112
    # GEP post-training on rendered robot-domain RGB-D (init: the official DA-V2 file if you have it).
    gep_render_episodes: int = 60
    gep_frames_per_episode: int = 6
    gep_epochs: int = 6
    gep_image_size: int = 112
    gep_init: str | None = None
    # Policy training: the preset of the policy (GeoAlignConfig), its training (TrainConfig; steps overrides
    # its step count) and the GEP post-training (PostTrainConfig), which all have paper, cpu and tiny.
    train_preset: str = "cpu"
    steps: int | None = None
    use_feature_cache: bool = True
    policy_overrides: dict[str, Any] = field(default_factory=dict)  # GeoAlignConfig field overrides
    # Evaluation: episodes per task on seeds eval_seed .. eval_seed + episodes - 1.
    episodes: int = 20
    eval_seed: int = 1000
    max_steps: int | None = None  # cap on steps per episode (None: each task's budget)
    latency_calls: int = 20  # timed chunk predictions per variant for the runtime table

    PRESETS: ClassVar[dict] = {
        # The paper's ALOHA protocol: its data regime and 20 trials per task (evaluation appendix),
        # three views at 224 (training configuration table) and the paper training preset.
        "paper": {"cameras": ("cam_high", "cam_left_wrist", "cam_right_wrist"), "image_size": 224,
                  "train_preset": "paper", "gep_image_size": 518, "gep_render_episodes": 2000,
                  "gep_frames_per_episode": 16, "gep_epochs": 8},
        # This machine: two views at 112, the cpu training preset (6,000 steps), 20 trials per task.
        "cpu": {},
    }

    def __post_init__(self):
        from geoalign_rl.policy.config import VARIANTS

        self.variants = tuple(self.variants)
        self.cameras = tuple(self.cameras)
        if self.tasks is not None:
            self.tasks = tuple(self.tasks)
        bad = [v for v in self.variants if v not in VARIANTS]
        check(not bad and len(set(self.variants)) == len(self.variants), "variants", self.variants,
              f"distinct names among {VARIANTS}")
        check(self.regime is not None or (self.num_demos or 0) > 0, "num_demos", self.num_demos,
              "a positive count when regime is None")
        check(self.episodes > 0, "episodes", self.episodes, "a positive number of episodes per task")
        check(self.latency_calls > 0, "latency_calls", self.latency_calls, "a positive number of calls")

    def task_ids(self) -> list[str]:
        from geoalign_rl.tasks.registry import suite_tasks

        tasks = suite_tasks(self.suite)
        if self.tasks is None:
            return tasks
        missing = [t for t in self.tasks if t not in tasks]
        if missing:
            raise ValueError(f"tasks {missing} are not in suite {self.suite!r}: expected some of {tasks}")
        return list(self.tasks)


class _Timings:
    """Wall seconds per stage, added up over resumed invocations (``OUT/timings.json``).

    A stage's time is added when it ends, also by an error or Ctrl-C; the minutes of a process that is
    killed outright (SIGKILL, a lost machine) are not counted.
    """

    def __init__(self, path: Path):
        self.path = path
        self.seconds: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}

    def add(self, stage: str, seconds: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds
        atomic_write_text(self.path, json.dumps(self.seconds, indent=1))

    @contextlib.contextmanager
    def stage(self, stage: str):
        """Adds the wall time of the ``with`` body to ``stage``, however the body ends."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - t0)


def run_ablation(config: AblationConfig, out: str | os.PathLike, show_progress: bool = True) -> Path:
    """Runs (or resumes) every stage of the ablation; returns the path of ``RESULTS.md``."""
    from geoalign_rl.demos import CollectConfig, DemoStore, collect
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy, training_seeds
    from geoalign_rl.training.config import TrainConfig

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pin_settings(out / "ablation.json", config.to_dict(),
                 refusal="{dir} holds an ablation with other settings ({changed} differ): "
                         "use a new --out, or the same settings to resume")
    timings = _Timings(out / "timings.json")
    tasks = config.task_ids()

    with timings.stage("demonstrations"):
        for task in tasks:
            collect(CollectConfig(task=task, num=config.num_demos, regime=None if config.num_demos else config.regime,
                                  seed=config.demo_seed, cameras=config.cameras, image_size=config.image_size,
                                  depth=False), out / "demos")
    store = DemoStore(out / "demos")
    evaluated = set(range(config.eval_seed, config.eval_seed + config.episodes))
    demo_seeds = training_seeds([store])  # what every variant's checkpoint will record
    for task in tasks:  # now, not after hours of training: every variant's evaluation would be refused
        seen = demo_seeds.get(task, set()) & evaluated
        if seen:
            raise ConfigError(f"AblationConfig.eval_seed={config.eval_seed} is invalid: the evaluation seeds of {task} "
                              f"include {len(seen)} demonstration seeds ({min(seen)}-{max(seen)}): expected an "
                              f"eval_seed past them")

    with timings.stage("gep post-training"):
        gep = _post_train_gep(config, out)
    weights = {"post_trained": str(gep / "post_trained.pth"), "base": str(gep / "before.pth")}

    pin_settings(out / "fingerprints.json", {
        "demos": _store_digest(store), "gep post_trained": _weights_digest(weights["post_trained"]),
        "gep base": _weights_digest(weights["base"])},
        refusal="{dir}: the rebuilt {changed} differ from the ones this ablation's finished variants were trained "
                "on ({path}): only the variant may differ, so finish this run where those files are, or start the "
                "whole ablation again in a new --out")

    records_dir = out / "eval"
    for variant in config.variants:
        log_path, latency_path = records_dir / f"episodes.{variant}.jsonl", records_dir / f"latency.{variant}.json"
        if latency_path.exists() and not _missing_episodes(config, tasks, log_path):
            log.info("%s is finished (%s holds every episode); not retrained", variant, log_path)
            continue
        if log_path.exists() and not (out / "runs" / variant / "policy").exists():
            raise ValueError(
                f"{log_path} holds episodes of a {variant} policy whose checkpoint ({out / 'runs' / variant}) is "
                "gone, and the variant is not finished: a retrained policy's episodes must not join them. "
                "Carry only finished variants' logs to a new folder, or delete this log to evaluate anew")
        with timings.stage(f"train {variant}"):
            overrides = dict(config.policy_overrides, gep_checkpoint=weights["post_trained"],
                             gep_base_checkpoint=weights["base"])
            policy_cfg = policy_config_for_store(store, config.train_preset, variant, **overrides)
            cache = None
            if config.use_feature_cache and variant not in ("rgb_only", "unfrozen_encoder"):
                cache = _feature_cache(store, policy_cfg,
                                       out / "cache" / ("base" if variant == "no_post_training" else "post_trained"))
            steps = {"steps": config.steps} if config.steps else {}
            policy_dir = train_policy(out / "demos", out / "runs" / variant, policy_config=policy_cfg,
                                      train_config=TrainConfig.from_preset(config.train_preset, **steps),
                                      feature_cache=cache, show_progress=show_progress)
        with timings.stage(f"eval {variant}"):
            latencies = _evaluate_variant(config, policy_dir, tasks, log_path)
            _write_json(latency_path, latencies)
        _write_results(config, out, tasks, timings)
    return _write_results(config, out, tasks, timings)


def _missing_episodes(config: AblationConfig, tasks: list[str], log_path: Path) -> int:
    """How many of the evaluation episodes (task, seed) the log at ``log_path`` does not hold yet."""
    from geoalign_rl.reporting.episode_log import merge_logs

    done = {(r["task"], r["seed"]) for r in merge_logs([log_path])} if log_path.exists() else set()
    seeds = range(config.eval_seed, config.eval_seed + config.episodes)
    return sum((task, seed) not in done for task in tasks for seed in seeds)


def _store_digest(store) -> str:
    """sha256 of the store's episodes in order (each episode's manifest entry holds the sha256 of its rows)."""
    digest = hashlib.sha256()
    for e in store.episodes:
        digest.update(f"{e.task}:{e.seed}:{e.sha256};".encode())
    return digest.hexdigest()


def _weights_digest(path: str | os.PathLike) -> str:
    """sha256 of a weight file's tensors (names in sorted order, then their bytes), not of its container."""
    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)
    digest = hashlib.sha256()
    for name in sorted(state):
        digest.update(name.encode())
        digest.update(state[name].detach().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _write_json(path: Path, value: Any) -> None:
    atomic_write_text(path, json.dumps(value, indent=1))


def _post_train_gep(config: AblationConfig, out: Path) -> Path:
    from geoalign_rl.geometry.render import RenderConfig, render_dataset
    from geoalign_rl.geometry.train import PostTrainConfig, post_train

    rgbd, run = out / "rgbd", out / "gep"
    if not (rgbd / "meta.json").exists():
        render_dataset(RenderConfig.from_preset("cpu", source="mujoco", episodes=config.gep_render_episodes,
                                                frames_per_episode=config.gep_frames_per_episode,
                                                width=max(config.gep_image_size, 112), height=max(config.gep_image_size, 112)), rgbd)
    post_train(PostTrainConfig.from_preset(config.train_preset, epochs=config.gep_epochs, image_size=config.gep_image_size),
               rgbd, run, init=config.gep_init)
    metrics = run / "depth_metrics.json"
    if not metrics.exists():
        from geoalign_rl.geometry.dataset import RGBDDataset
        from geoalign_rl.geometry.train import constant_baseline, default_device, evaluate
        from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2

        ds, size = RGBDDataset(rgbd), config.gep_image_size
        rows = {
            "before post-training": evaluate(load_depth_anything_v2(run / "before.pth").to(default_device()), ds, "test", size),
            "post-trained": evaluate(load_depth_anything_v2(run / "post_trained.pth").to(default_device()), ds, "test", size),
            "constant (train median)": constant_baseline(ds, "test", size),
        }
        _write_json(metrics, rows)
    return run


def _feature_cache(store, policy_cfg, path: Path) -> Path:
    from geoalign_rl.geometry.cache import build_feature_cache, images_from_tensordict
    from geoalign_rl.models.gep_encoder import GEPEncoder

    if not (path / "meta.json").exists():
        encoder = GEPEncoder(policy_cfg.resolved_gep())
        images, cameras = images_from_tensordict(store.root, list(policy_cfg.camera_names))
        build_feature_cache(encoder, images, path, cameras=cameras)
    return path


def _evaluation_job(config: AblationConfig, policy_dir: Path, tasks: list[str], log_path: Path) -> EvaluationJob:
    """The evaluation of one variant's checkpoint: every task on the shared seeds, into ``log_path``."""
    from geoalign_rl.evaluation_job import EvaluationJob

    return EvaluationJob(out=log_path.parent, log_name=log_path.stem, tasks=tuple(tasks), checkpoint=policy_dir,
                         episodes=config.episodes, seed=config.eval_seed, max_steps=config.max_steps)


def _evaluate_variant(config: AblationConfig, policy_dir: Path, tasks: list[str], log_path: Path) -> list[float]:
    """Evaluates one checkpoint on every task (resumable); returns its chunk latencies in ms."""
    from geoalign_rl.evaluation_job import run_evaluation

    run_evaluation(_evaluation_job(config, policy_dir, tasks, log_path), report=False)
    return _chunk_latencies(config, policy_dir, tasks[0])


def _chunk_latencies(config: AblationConfig, policy_dir: Path, task: str) -> list[float]:
    """The runtime table's samples (ms): one observation of ``task`` -> one chunk, batch 1, after a warm-up."""
    import torch
    from tensordict import TensorDict

    from geoalign_rl.tasks import make_env
    from geoalign_rl.policy.checkpoint import load_policy

    actor = load_policy(policy_dir)
    actor.eval()
    env = make_env(task, **actor.config.env_options())
    latencies: list[float] = []
    try:
        with torch.inference_mode():
            obs = env.reset(TensorDict({keys.SEED: torch.tensor([config.eval_seed])}, []))
            actor(obs.clone())  # warm-up
            for _ in range(config.latency_calls):
                t = time.perf_counter()
                actor(obs.clone())
                latencies.append(1000 * (time.perf_counter() - t))
    finally:
        env.close()
    return latencies


def _write_results(config: AblationConfig, out: Path, tasks: list[str], timings: _Timings) -> Path:
    import platform

    import torch

    from geoalign_rl.geometry.metrics import format_table
    from geoalign_rl.reporting.episode_log import merge_logs
    from geoalign_rl.reporting.success_table import bar_chart, markdown_table, progress_table, summarize

    records = []  # one log per variant: episodes are keyed by (task, seed) within a variant
    for variant in config.variants:
        path = out / "eval" / f"episodes.{variant}.jsonl"
        records += merge_logs([path]) if path.exists() else []
    for r in records:
        r["variant"] = LABELS[r["variant"]]
    summary = summarize(records)
    rows = [LABELS[v] for v in PAPER_ORDER if v in config.variants]
    bar_chart(summary, out / "ablation.png", highlight=LABELS["geoalign"], title=f"Ablation on {config.suite}")
    latency = {v: json.loads(p.read_text()) for v in config.variants
               if (p := out / "eval" / f"latency.{v}.json").exists()}
    pending = [v for v in config.variants if v not in latency or _missing_episodes(config, tasks, out / "eval" / f"episodes.{v}.jsonl")]
    status = (f"**In progress**: not finished yet: {', '.join(pending)} (their rows are missing or partial)."
              if pending else "All variants finished.")
    runtime = ["| Variant | ms per action chunk (median) | Hz |", "| --- | ---: | ---: |"]
    for v in [v for v in PAPER_ORDER if v in latency]:
        ms = statistics.median(latency[v])
        runtime.append(f"| {LABELS[v]} | {ms:.1f} | {1000 / ms:.1f} |")
    depth = json.loads((out / "gep" / "depth_metrics.json").read_text())
    wall = "\n".join(f"| {k} | {v / 60:.1f} |" for k, v in timings.seconds.items())
    text = f"""# Controlled ablation: {config.suite}

Command: `geoalign ablate --suite {config.suite} --out {out}` (settings in `{out}/ablation.json`).
Machine: {platform.machine()}, {os.cpu_count()} CPU cores, torch {torch.__version__}, {"CUDA" if torch.cuda.is_available() else "no GPU"}.
Tasks: {len(tasks)}; {config.episodes} evaluation episodes per task on seeds {config.eval_seed}..{config.eval_seed + config.episodes - 1}, shared by every variant.
Every variant is evaluated from its last checkpoint. Success is in percent, with the Wilson 95% interval in brackets.
{status}

{markdown_table(summary, row_order=rows)}

## Progress: furthest stage of the staged dense reward (mean peak reward per episode, percent)

An episode's peak per-step reward is how far it got, which separates variants whose success rates
are all near zero. On the ALOHA tasks the reward is normalized to [0, 1]: below 25 (20 for
transparent_bottle) it is 25 (20) x (1 - tanh(10 d)) for the nearest gripper's distance d to the object
in metres: about 0.1 at reset, 2.4 at 15 cm, 25 at contact; from 50 (40) the object is held; 100 is success.
Mean over the same episodes, normal-approximation 95% interval.

{progress_table(records, row_order=rows)}

## Runtime (batch 1, {config.latency_calls} timed chunk predictions, this machine)

{chr(10).join(runtime)}

## GEP post-training: held-out depth metrics

{format_table(depth)}

## Wall time per stage (minutes, summed over resumed runs; a killed process's minutes are not counted)

| stage | minutes |
| --- | ---: |
{wall}
"""
    path = out / "RESULTS.md"
    atomic_write_text(path, text)
    return path
