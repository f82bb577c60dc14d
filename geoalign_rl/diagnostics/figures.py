"""The paper's diagnostic figures as matplotlib PNGs: depth panel, attention panel, success chart, curves.

* :func:`depth_panel`: per view, the RGB, the measured depth and the GEP branch's predicted depth in
  the same crop (the GEP preprocessing's resize and center crop) and on one color scale per view.
* :func:`attention_panel`: the aligner's attention of every query (rows: views, columns: queries),
  averaged over heads or for one head, over the GEP-cropped RGB.
* :func:`success_chart`: the success bar chart across variants and tasks from evaluation logs
  (:func:`geoalign_rl.reporting.success_table.bar_chart`).
* :func:`training_curves`: the curves of a training run's ``scalars/*.csv`` (``step,value`` rows).
* :func:`rollout_inputs`: reset a task with a seed (measured depth on) and run the actor once, the
  inputs the first two figures need.

Every figure is written atomically (temporary file, then ``os.replace``) and its path returned.

Example:
    >>> import tempfile, numpy as np, torch
    >>> from pathlib import Path
    >>> d = Path(tempfile.mkdtemp())
    >>> rgb = torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8)
    >>> depth = torch.rand(2, 28, 28) + 0.5
    >>> depth_panel(rgb, depth, depth * 1.1, d / "depth.png", size=28).name
    'depth.png'
    >>> attention_panel(rgb, torch.rand(2, 4, 2, 4, 4), d / "attn.png", size=28).name
    'attn.png'
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geoalign_rl.atomic import atomic_write
from geoalign_rl.diagnostics.recording import attention_overlay, gep_view, predicted_depth
from geoalign_rl.models.preprocess import preprocess_depth, preprocess_images

__all__ = ["depth_panel", "attention_panel", "success_chart", "training_curves", "rollout_inputs",
           "gep_depth_inputs"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        _plt().close(fig)
    return path


def depth_panel(
    rgb: torch.Tensor,
    measured: torch.Tensor | None,
    predicted: torch.Tensor,
    path: str | os.PathLike,
    *,
    size: int,
    max_depth: float | None = None,
    camera_names: Sequence[str] | None = None,
) -> Path:
    """RGB | measured depth | predicted depth, one row per view, same crop and color scale per row.

    The color scale of a row spans the 2nd-98th percentile of its valid depths; measured depth beyond
    ``max_depth`` (the far plane of the renderer, e.g. sky) is shown blank and left out of the scale.

    Args:
        rgb: camera images, uint8 ``[V, 3, H, W]``.
        measured: the sim's metric depth ``[V, H, W]`` (0 or non-finite = invalid), or ``None``.
        predicted: the GEP backbone's depth ``[V, size, size]`` (:func:`predicted_depth`).
        size: the GEP input size (the crop both RGB and measured depth are brought to).
        max_depth: the metric head's range in metres (``GEPConfig.max_depth``), or ``None``.
    """
    V = rgb.shape[0]
    if predicted.shape != (V, size, size):
        raise ValueError(f"predicted depth of shape {tuple(predicted.shape)} is invalid: expected ({V}, {size}, {size})")
    if measured is not None and (measured.ndim != 3 or measured.shape[0] != V):
        raise ValueError(f"measured depth of shape {tuple(measured.shape)} is invalid: expected [{V}, H, W]")
    names = list(camera_names) if camera_names is not None else [f"view {v}" for v in range(V)]
    view = gep_view(rgb, size).numpy()  # [V, S, S, 3]
    meas = None if measured is None else preprocess_depth(measured.float(), size).numpy()  # [V, S, S]
    if meas is not None:
        meas = np.where(np.isfinite(meas) & (meas > 0) & (meas <= (max_depth or np.inf)), meas, np.nan)
    pred = predicted.float().numpy()
    plt = _plt()
    cols = 3 if meas is not None else 2
    fig, axes = plt.subplots(V, cols, figsize=(3.0 * cols + 0.8, 2.8 * V), squeeze=False)
    for v in range(V):
        valid = [pred[v][np.isfinite(pred[v])]]
        if meas is not None:
            valid.append(meas[v][np.isfinite(meas[v])])
        values = np.concatenate(valid)
        vmin, vmax = (np.percentile(values, [2, 98]) if values.size else (0.0, 1.0))
        vmax = max(vmax, vmin + 1e-6)
        axes[v, 0].imshow(view[v])
        axes[v, 0].set_title(f"{names[v]}: RGB")
        panels = ([("measured depth", meas[v])] if meas is not None else []) + [("predicted depth", pred[v])]
        for c, (title, d) in enumerate(panels, start=1):
            im = axes[v, c].imshow(np.where(np.isfinite(d), d, np.nan), cmap="turbo", vmin=vmin, vmax=vmax)
            axes[v, c].set_title(title)
        fig.colorbar(im, ax=list(axes[v, 1:]), label="m", shrink=0.9)
        for ax in axes[v]:
            ax.set_xticks([])
            ax.set_yticks([])
    return _save(fig, path)


def attention_panel(
    rgb: torch.Tensor,
    attention: torch.Tensor,
    path: str | os.PathLike,
    *,
    size: int,
    head: int | None = None,
    camera_names: Sequence[str] | None = None,
) -> Path:
    """Heat maps of every query over every view for one step (rows: views, columns: queries).

    Args:
        rgb: camera images, uint8 ``[V, 3, H, W]``.
        attention: the aligner's weights ``[heads, K, V, h, w]`` (``keys.GEO_ATTENTION`` of one step).
        size: the GEP input size (the heat maps are drawn over the GEP-cropped RGB).
        head: one head, or ``None`` for the mean over heads.
    """
    if attention.ndim != 5 or attention.shape[2] != rgb.shape[0]:
        raise ValueError(f"attention of shape {tuple(attention.shape)} is invalid: expected [heads, K, {rgb.shape[0]}, h, w]")
    heads, K, V = attention.shape[:3]
    if head is not None and not 0 <= head < heads:
        raise ValueError(f"head={head} is invalid: expected None or an integer in [0, {heads})")
    a = attention.float().mean(0) if head is None else attention[head].float()  # [K, V, h, w]
    view = gep_view(rgb, size).numpy()  # [V, S, S, 3]
    names = list(camera_names) if camera_names is not None else [f"view {v}" for v in range(V)]
    plt = _plt()
    fig, axes = plt.subplots(V, K, figsize=(2.2 * K, 2.3 * V), squeeze=False)
    for v in range(V):
        for k in range(K):
            axes[v, k].imshow(attention_overlay(view[v], a[k, v].numpy()))
            axes[v, k].set_xticks([])
            axes[v, k].set_yticks([])
            if v == 0:
                axes[v, k].set_title(f"query {k}")
        axes[v, 0].set_ylabel(names[v])
    fig.suptitle("state-query attention" + (" (mean over heads)" if head is None else f" (head {head})"))
    fig.tight_layout()
    return _save(fig, path)


def success_chart(eval_dirs: Sequence[str | os.PathLike], path: str | os.PathLike, *, title: str = "Success rate") -> Path:
    """The success bar chart (variants x tasks, Wilson 95% bars) of the ``episodes*.jsonl`` in ``eval_dirs``.

    Each folder's logs (its shards) are merged; folders are concatenated, so one folder per variant works.
    """
    from geoalign_rl.reporting.episode_log import merge_logs
    from geoalign_rl.reporting.success_table import bar_chart, summarize

    folders = [sorted(Path(d).glob("episodes*.jsonl")) for d in eval_dirs]
    if not any(folders):
        raise FileNotFoundError(f"no episodes*.jsonl in {[str(d) for d in eval_dirs]}: expected `geoalign eval --out` folders")
    records = [r for logs in folders if logs for r in merge_logs(logs)]
    if not records:
        raise ValueError(f"the episode logs {[str(p) for logs in folders for p in logs]} hold no episodes")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return bar_chart(summarize(records), path, title=title)


def _read_scalar(path: Path) -> tuple[np.ndarray, np.ndarray]:
    points: dict[int, float] = {}
    with open(path) as f:
        for row in csv.reader(f):
            try:
                points[int(float(row[0]))] = float(row[1])  # the last value per step wins after a resume
            except (ValueError, IndexError):
                continue  # a header or a truncated last line
    steps = np.array(sorted(points))
    return steps, np.array([points[s] for s in steps])


def training_curves(run_dirs: Sequence[str | os.PathLike], path: str | os.PathLike,
                    scalars: Sequence[str] = ("loss",), labels: Sequence[str] | None = None) -> Path:
    """One panel per scalar (``RUN/scalars/<name>.csv``), one line per run; the loss on a log scale."""
    runs = [Path(d) for d in run_dirs]
    labels = list(labels) if labels is not None else [d.name for d in runs]
    if len(labels) != len(runs):
        raise ValueError(f"labels={labels} is invalid: expected one label per run ({len(runs)})")
    plt = _plt()
    fig, axes = plt.subplots(1, len(scalars), figsize=(4.5 * len(scalars), 3.2), squeeze=False)
    for ax, name in zip(axes[0], scalars):
        for run, label in zip(runs, labels):
            csv_path = run / "scalars" / f"{name}.csv"
            if not csv_path.exists():
                raise FileNotFoundError(f"{csv_path} does not exist: expected a `geoalign train --out` run directory")
            steps, values = _read_scalar(csv_path)
            if not len(steps):
                raise ValueError(f"{csv_path} holds no step,value rows")
            ax.plot(steps, values, label=label)
        ax.set_xlabel("step")
        ax.set_ylabel(name)
        if name == "loss":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if len(runs) > 1:
            ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def gep_depth_inputs(checkpoint: str | os.PathLike, task: str, *, seed: int = 0, size: int = 112,
                     max_depth: float = 20.0) -> dict[str, Any]:
    """The reset frame of ``task`` (``seed``, its default cameras, measured depth on) and a DA-V2 file's depth of it.

    For a GEP checkpoint on its own (``geoalign geometry train``'s ``post_trained.pth``, or an official
    ``depth_anything_v2_vits.pth``) rather than a policy's GEP stage: the depth panel of a run whose
    policy has no GEP branch. ``size`` is the model's input crop (a multiple of 14). Returns the keys
    of :func:`rollout_inputs` except ``attention``.
    """
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2
    from geoalign_rl.tasks import make_env

    if size <= 0 or size % 14:
        raise ValueError(f"size={size} is invalid: expected a positive multiple of 14 (the DA-V2 patch size)")
    model = load_depth_anything_v2(checkpoint, max_depth=max_depth).eval()
    env = make_env(task, depth=True)
    try:
        cams = list(env.camera_names)
        td = env.reset(TensorDict({keys.SEED: torch.tensor([int(seed)])}, []))
    finally:
        env.close()
    rgb = torch.stack([td.get(keys.image_key(c)) for c in cams])  # [V, 3, H, W]
    depths = [td.get(keys.depth_key(c), None) for c in cams]
    with torch.no_grad():
        predicted = model(preprocess_images(rgb, size)).float()  # [V, S, S]
    return {
        "rgb": rgb,
        "measured": None if any(d is None for d in depths) else torch.stack(depths).float(),
        "predicted": predicted,
        "size": size,
        "max_depth": max_depth,
        "camera_names": cams,
    }


@torch.no_grad()
def rollout_inputs(actor, task: str, *, seed: int = 0, steps: int = 0) -> dict[str, Any]:
    """Resets ``task`` with ``seed`` (measured depth on), takes ``steps`` policy steps, runs the actor once.

    ``actor`` is a :class:`~geoalign_rl.policy.actor.GeoAlignActor` built with ``keep_intermediates=True``.
    Returns ``rgb [V, 3, H, W]``, ``measured [V, H, W]`` (or None), ``predicted [V, S, S]``,
    ``attention [heads, K, V, h, w]``, ``size``, ``max_depth`` and ``camera_names``.
    """
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    from geoalign_rl import keys
    from geoalign_rl.tasks import make_env

    cfg = actor.config
    if keys.GEP_STAGE not in actor.module:
        raise ValueError(f"variant {cfg.variant!r} has no GEP branch: no depth or attention figures")
    env = make_env(task, **cfg.env_options(), depth=True)
    try:
        cfg.check_env(env)
        td = env.reset(TensorDict({keys.SEED: torch.tensor([int(seed)])}, []))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td.clone())
            for t in range(steps):
                td.set(keys.ACTION, out.get(keys.ACTION_CHUNK)[t % cfg.replan_every].clone())
                td = env.step(td)
                if bool(td.get((keys.NEXT, keys.DONE)).any()):
                    raise ValueError(f"steps={steps} is invalid: the episode of seed {seed} ended after {t + 1} steps")
                td = step_mdp(td)
                if (t + 1) % cfg.replan_every == 0 or t + 1 == steps:
                    out = actor(td.clone())
    finally:
        env.close()
    cams = list(cfg.camera_names)
    rgb = torch.stack([td.get(keys.image_key(c)) for c in cams])  # [V, 3, H, W]
    depths = [td.get(keys.depth_key(c), None) for c in cams]
    return {
        "rgb": rgb,
        "measured": None if any(d is None for d in depths) else torch.stack(depths).float(),
        "predicted": predicted_depth(actor, rgb),
        "attention": out.get(keys.GEO_ATTENTION),
        "size": actor.stage(keys.GEP_STAGE).encoder.config.image_size,
        "max_depth": actor.stage(keys.GEP_STAGE).encoder.config.max_depth,
        "camera_names": cams,
    }
