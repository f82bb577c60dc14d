"""Dataset statistics: per-dimension mean/std/min/max of state and action, and a store summary.

:func:`compute_stats` gives the normalization statistics a policy needs (the paper normalizes
actions the same way for every variant, Appendix "Policy training protocol"); :func:`summarize`
is what ``geoalign demos info`` prints.

Example:
    >>> import torch
    >>> stats = FeatureStats.from_tensor(torch.tensor([[0.0, 2.0], [2.0, 2.0]]))
    >>> stats.mean, stats.std, stats.min, stats.max
    (tensor([1., 2.]), tensor([1., 0.]), tensor([0., 2.]), tensor([2., 2.]))
    >>> stats.normalize(torch.tensor([2.0, 2.0]))
    tensor([1., 0.])
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Sequence

import torch

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.demos.store import DemoStore, key_name

__all__ = ["FeatureStats", "compute_stats", "save_stats", "load_stats", "summarize", "format_summary"]


@dataclasses.dataclass
class FeatureStats:
    """Per-dimension statistics of one feature over all frames (population std)."""

    mean: torch.Tensor  # [D]
    std: torch.Tensor  # [D]
    min: torch.Tensor  # [D]
    max: torch.Tensor  # [D]
    count: int  # number of frames

    @classmethod
    def from_tensor(cls, x: torch.Tensor) -> "FeatureStats":
        """Statistics of ``x`` ``[N, D]`` over its first dimension."""
        if x.dim() != 2 or x.shape[0] == 0:
            raise ValueError(f"expected a non-empty [N, D] tensor: got shape {list(x.shape)}")
        x = x.double()
        return cls(
            mean=x.mean(0).float(),
            std=x.std(0, correction=0).float(),
            min=x.min(0).values.float(),
            max=x.max(0).values.float(),
            count=int(x.shape[0]),
        )

    def normalize(self, x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        """``(x - mean) / std``; a constant dimension (std 0) maps to 0."""
        return (x - self.mean) / self.std.clamp_min(eps) * (self.std > eps)

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize` (constant dimensions come back as their mean)."""
        return x * self.std + self.mean

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "min": self.min.tolist(),
                "max": self.max.tolist(), "count": self.count}

    @classmethod
    def from_dict(cls, d: dict) -> "FeatureStats":
        return cls(**{k: torch.tensor(d[k], dtype=torch.float32) for k in ("mean", "std", "min", "max")},
                   count=int(d["count"]))


def compute_stats(
    store: DemoStore,
    features: Sequence[str | tuple[str, ...]] = (keys.STATE, keys.ACTION),
    successful_only: bool = True,
) -> dict[str, FeatureStats]:
    """Statistics of ``features`` (default state and action) over the store's frames.

    Returns:
        Slash-joined key (e.g. ``"observation/state"``) -> :class:`FeatureStats`.
    """
    episodes = [e for e in store.episodes if e.success or not successful_only]
    if not episodes:
        raise ValueError(f"{store.root} has no {'successful ' if successful_only else ''}episodes to compute statistics of")
    rows = torch.cat([torch.arange(e.start, e.stop) for e in episodes])
    out = {}
    for key in features:
        name = key_name(key if isinstance(key, tuple) else (key,))
        if name not in store.schema:
            raise KeyError(f"{name!r} is not in the store: it has {sorted(store.schema)}")
        x = store.frames.get(key)[rows]
        out[name] = FeatureStats.from_tensor(x.reshape(x.shape[0], -1))
    return out


def save_stats(stats: dict[str, FeatureStats], path: str | os.PathLike) -> None:
    """Writes ``stats`` as JSON, atomically."""
    atomic_write_text(path, json.dumps({k: v.to_dict() for k, v in stats.items()}, indent=1), fsync=True)


def load_stats(path: str | os.PathLike) -> dict[str, FeatureStats]:
    """Reads what :func:`save_stats` wrote."""
    return {k: FeatureStats.from_dict(v) for k, v in json.loads(Path(path).read_text()).items()}


def summarize(store: DemoStore) -> dict:
    """Counts, lengths, tasks, expert attempts, cameras and state/action statistics of ``store``, and
    which episodes hold NaN or inf states or actions (``non_finite``)."""
    lengths = [e.length for e in store.episodes]
    attempts = store.attempts
    summary = {
        "root": str(store.root),
        "episodes": store.num_episodes,
        "successes": store.num_successes,
        "frames": store.num_frames,
        "tasks": sorted({e.task for e in store.episodes}),
        "cameras": store.cameras,
        "depth": any(k.startswith(key_name(keys.DEPTH) + "/") for k in store.schema),
        "length": {"min": min(lengths), "mean": sum(lengths) / len(lengths), "max": max(lengths)} if lengths else None,
        "attempts": len(attempts),
        "attempt_successes": sum(bool(a["success"]) for a in attempts),
        "stats": {},
        "non_finite": {},  # name -> {"nan", "inf", "episodes"}: only features that hold NaN or inf
    }
    for key in (keys.STATE, keys.ACTION):
        name = key_name(key if isinstance(key, tuple) else (key,))
        if name in store.schema and store.num_frames:
            summary["stats"][name] = compute_stats(store, [key], successful_only=False)[name].to_dict()
            x = store.frames.get(key).reshape(store.num_frames, -1)
            bad_rows = (~torch.isfinite(x)).any(1)
            if bool(bad_rows.any()):
                episodes = sorted(set(store.frames.get(keys.EPISODE)[bad_rows].tolist()))
                summary["non_finite"][name] = {"nan": int(torch.isnan(x).sum()), "inf": int(torch.isinf(x).sum()),
                                               "episodes": [store.episodes[i].name for i in episodes]}
    return summary


def format_summary(summary: dict) -> str:
    """The text ``geoalign demos info`` prints."""
    lines = [
        f"store: {summary['root']}",
        f"episodes: {summary['episodes']} ({summary['successes']} successful)",
        f"frames: {summary['frames']}",
        f"tasks: {', '.join(summary['tasks']) or '-'}",
        f"cameras: {', '.join(summary['cameras']) or '-'}" + (" (+depth)" if summary["depth"] else ""),
    ]
    if summary["length"]:
        ln = summary["length"]
        lines.append(f"length: min {ln['min']}, mean {ln['mean']:.1f}, max {ln['max']}")
    if summary["attempts"]:
        rate = summary["attempt_successes"] / summary["attempts"]
        lines.append(f"expert attempts: {summary['attempts']} ({summary['attempt_successes']} successful, {rate:.0%})")
    for name, st in summary["stats"].items():
        lines.append(f"{name} [{len(st['mean'])}]:")
        for field in ("mean", "std", "min", "max"):
            lines.append(f"  {field:>4}: " + " ".join(f"{v:+.3f}" for v in st[field]))
    for name, bad in summary.get("non_finite", {}).items():
        shown = ", ".join(bad["episodes"][:5]) + (f" and {len(bad['episodes']) - 5} more" if len(bad["episodes"]) > 5 else "")
        lines.append(f"warning: {name} holds {bad['nan']} NaN and {bad['inf']} inf values (in {shown}): "
                     "training on them gives a NaN loss")
    return "\n".join(lines)
