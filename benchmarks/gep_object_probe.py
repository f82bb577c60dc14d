"""Linear probe: how well do a GEP feature cache's first-frame features locate each task's object?

A diagnostic for the ablation's ``no_post_training`` row (random-init DA-V2 features gave the policy
more progress than the post-trained ones). For every demonstration episode of an ablation run, the
scene is reset from the episode's seed and the position of the object the gripper must reach (the
one the staged reward measures the distance to) is read from the physics. A ridge regression then
predicts that object's table-plane position (x, y) from frame 0 of the episode (before the arm
moves), for each feature set:

* ``gep:<cache>``: the cache's cam_high GEP grid, flattened (96 x 16 x 16 at 112x112 input);
* ``pixels``: the cam_high RGB image average-pooled to the same 16x16 grid (768 values), a baseline
  that knows nothing about geometry;
* ``policy:<dir>`` (``--policy DIR``, repeatable): a trained policy's semantic tokens of frame 0
  (every view and the instruction tokens, flattened), the context its action head cross-attends to.
  With ``--demos`` (the store the policy was trained on, no ablation run needed) this asks whether
  an image policy's context says where the object is (see ``geoalign policy reliance`` for whether
  its head then uses it).

Targets are centred per task (so the probe must localise the object inside a task's randomisation
range, not recognise the task), features are standardised, all with training-fold statistics only.
Cross-validation is grouped by episode (one frame per episode), 5 folds stratified by task, repeated
with ``--repeats`` fold assignments (mean and spread over the repeats); every feature set sees the same
folds. The ridge strength is picked per feature set by the best mean held-out R^2 over a fixed grid (an
equal, small optimism for every row). R^2 = 0 is "predict each task's mean position".

Run (reads the run's caches and demo store; single-threaded, 10-20 s here)::

    .venv/bin/python benchmarks/gep_object_probe.py --run /work/runs/ablation_cpu2 \
        --out benchmarks/gep_object_probe_aloha_cpu.md
    .venv/bin/python benchmarks/gep_object_probe.py --demos R/demos/transfer_cube \
        --policy R/train/transfer_cube_12k/policy
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import geoalign_rl  # noqa: F401  (MUJOCO_GL before torchrl)
import numpy as np
import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.demos.store import DemoStore
from geoalign_rl.tasks import make_env

#: the body whose distance to the nearest gripper the task's staged reward measures before the grasp
TARGET_BODY = {
    "aloha/transfer_cube": "box",
    "aloha/clear_tape": "tape",
    "aloha/tape_roll_insertion": "small_roll",
    "aloha/transparent_bottle": "ice_cube",
    **{f"aloha/plate_{r}": "block" for r in ("behind", "front", "left", "right", "top")},
}
ALPHAS = (1e-1, 1e0, 1e1, 1e2, 1e3, 1e4, 1e5)


def object_positions(episodes) -> np.ndarray:
    """[E, 3] position of each episode's target body right after the reset from its seed."""
    out = np.zeros((len(episodes), 3))
    envs: dict = {}
    for i, ep in enumerate(episodes):
        if ep.task not in TARGET_BODY:
            raise ValueError(f"task {ep.task!r} has no probe target: expected one of {sorted(TARGET_BODY)}")
        if ep.task not in envs:
            env = make_env(ep.task, cameras=("cam_high",), image_size=32)
            base = env
            while not hasattr(base, "physics"):  # unwrap the TransformedEnv to the ALOHA env
                base = base.base_env
            envs[ep.task] = (env, base)
        env, base = envs[ep.task]
        env.reset(TensorDict({keys.SEED: torch.tensor([ep.seed])}, []))
        out[i] = base.physics.body_pos(TARGET_BODY[ep.task])
    for env, _ in envs.values():
        env.close()
    return out


def grouped_folds(tasks: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """Fold id per episode, stratified by task so every fold holds every task."""
    rng = np.random.default_rng(seed)
    fold = np.zeros(len(tasks), dtype=int)
    for t in np.unique(tasks):
        idx = rng.permutation(np.flatnonzero(tasks == t))
        fold[idx] = np.arange(len(idx)) % k
    return fold


def ridge_cv(X: np.ndarray, Y: np.ndarray, tasks: np.ndarray, fold: np.ndarray) -> dict:
    """Held-out R^2 and RMSE (cm) of a ridge probe for every ridge strength in ``ALPHAS``."""
    X = torch.as_tensor(X, dtype=torch.float64)
    preds = {a: np.zeros_like(Y) for a in ALPHAS}
    base = np.zeros_like(Y)  # each task's training-fold mean: the R^2 = 0 reference
    for f in np.unique(fold):
        tr, te = fold != f, fold == f
        mu_t = {t: Y[tr & (tasks == t)].mean(0) for t in np.unique(tasks)}
        Yc = Y - np.stack([mu_t[t] for t in tasks])  # [E, 2] centred per task
        mean, std = X[tr].mean(0), X[tr].std(0).clamp_min(1e-6)
        Z = (X - mean) / std  # [E, D]
        Ztr, Zte = Z[tr], Z[te]
        K = Ztr @ Ztr.T  # [Etr, Etr] dual (kernel) form: D >> E
        Kte = Zte @ Ztr.T  # [Ete, Etr]
        y = torch.as_tensor(Yc[tr])
        for a in ALPHAS:
            coef = torch.linalg.solve(K + a * torch.eye(K.shape[0], dtype=K.dtype), y)
            preds[a][te] = (Kte @ coef).numpy() + (Y - Yc)[te]
        base[te] = (Y - Yc)[te]
    sst = ((Y - base) ** 2).sum()
    rows = {a: (1 - ((Y - p) ** 2).sum() / sst, 100 * np.sqrt(((Y - p) ** 2).sum(1).mean())) for a, p in preds.items()}
    rows["baseline_rmse_cm"] = 100 * np.sqrt(((Y - base) ** 2).sum(1).mean())
    return rows


def ridge_repeated(X: np.ndarray, Y: np.ndarray, tasks: np.ndarray, folds: list[np.ndarray]) -> dict:
    """``ridge_cv`` over several fold assignments; the ridge strength with the best mean R^2."""
    runs = [ridge_cv(X, Y, tasks, f) for f in folds]
    best = max(ALPHAS, key=lambda a: np.mean([r[a][0] for r in runs]))
    r2 = np.array([r[best][0] for r in runs])
    rmse = np.array([r[best][1] for r in runs])
    return {"alpha": best, "r2": r2.mean(), "r2_std": r2.std(), "rmse_cm": rmse.mean(), "rmse_std": rmse.std(),
            "baseline_rmse_cm": np.mean([r["baseline_rmse_cm"] for r in runs])}


def policy_tokens(policy_dir: Path, store: DemoStore, rows: np.ndarray) -> np.ndarray:
    """[E, L * d_v] the policy's semantic tokens of the store rows ``rows`` (flattened)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from geoalign_rl.demos.sampling import ActionChunkSampler
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import split_object_pose

    actor = load_policy(policy_dir, keep_intermediates=True)
    sampler = ActionChunkSampler(store, horizon=actor.config.horizon, obs_keys=actor.config.observation_keys())
    batch = split_object_pose(sampler.sample_at(torch.as_tensor(rows)), actor.config).exclude(keys.ACTION_CHUNK)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return actor(batch).get(keys.VLM_TOKENS).flatten(1).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--run", type=Path, help="an ablation run directory (demos/, cache/<name>/)")
    where.add_argument("--demos", type=Path, help="a demonstration store (no GEP caches: pixels and --policy rows)")
    ap.add_argument("--caches", default="base,post_trained",
                    help="comma-separated cache names under RUN/cache (with --run)")
    ap.add_argument("--policy", type=Path, action="append", default=[],
                    help="a policy checkpoint whose semantic tokens of frame 0 are probed (repeatable)")
    ap.add_argument("--camera", default="cam_high")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=10, help="fold assignments (seeds 0..repeats-1)")
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown table here")
    args = ap.parse_args()
    torch.set_num_threads(1)

    store = DemoStore(args.run / "demos" if args.run is not None else args.demos)
    episodes = store.episodes
    starts = np.array([ep.start for ep in episodes])
    tasks = np.array([ep.task for ep in episodes])
    Y = object_positions(episodes)[:, :2]  # [E, 2] table-plane position, metres
    folds = [grouped_folds(tasks, args.folds, seed) for seed in range(args.repeats)]

    sets: dict[str, np.ndarray] = {}
    for name in [c for c in args.caches.split(",") if c] if args.run is not None else []:
        meta = json.loads((args.run / "cache" / name / "meta.json").read_text())
        if args.camera not in meta["cameras"]:
            raise ValueError(f"camera {args.camera!r} is not in cache {name!r}: it holds {meta['cameras']}")
        feats = np.load(args.run / "cache" / name / "features.npy", mmap_mode="r")  # [N, V, C, h, w]
        v = meta["cameras"].index(args.camera)
        sets[f"gep:{name}"] = np.asarray(feats[starts, v], dtype=np.float32).reshape(len(starts), -1)
    images = store.frames[keys.image_key(args.camera)][torch.as_tensor(starts)].float() / 255  # [E, 3, H, W]
    grid = feats.shape[-1] if sets else 16
    pooled = torch.nn.functional.adaptive_avg_pool2d(images, grid)  # [E, 3, g, g]
    sets["pixels"] = pooled.reshape(len(starts), -1).numpy()
    for policy_dir in args.policy:
        sets[f"policy:{policy_dir}"] = policy_tokens(policy_dir, store, starts)

    lines = [
        f"Linear probe of the object position from frame 0 ({args.camera}), "
        f"{f'run `{args.run}`' if args.run is not None else f'store `{args.demos}`'}: "
        f"{len(episodes)} episodes of {len(np.unique(tasks))} tasks, {args.folds}-fold CV grouped by episode "
        f"and stratified by task, {args.repeats} fold assignments (mean ± std over them); "
        f"machine {platform.machine()}, torch {torch.__version__}.",
        "",
        "| features | dims | held-out R^2 (x, y; task means = 0) | RMSE cm | ridge alpha |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    res = {}
    for name, X in sets.items():
        r = res[name] = ridge_repeated(X, Y, tasks, folds)
        lines.append(f"| {name} | {X.shape[1]} | {r['r2']:.3f} ± {r['r2_std']:.3f} | {r['rmse_cm']:.2f} ± {r['rmse_std']:.2f} "
                     f"| {r['alpha']:g} |")
    lines += ["", f"Predicting each task's mean position: RMSE {res['pixels']['baseline_rmse_cm']:.2f} cm."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
