"""Depth metrics of the paper's held-out table: AbsRel, SqRel, RMSE, RMSE_log, log10, SiLog, delta1-3.

Each metric is computed per image over its valid ground-truth pixels (``0.001 <= D <= 20`` m, the
prediction clamped to the same range), then averaged over images; ``delta_i`` is the fraction of
pixels with ``max(D/D^, D^/D) < 1.25**i``. SiLog is ``sqrt(mean(d^2) - lambda * mean(d)^2)`` of
``d = log D^ - log D`` with ``lambda = SILOG_LAMBDA = 0.5``, exactly as in Depth Anything V2's
metric-depth evaluation (``metric_depth/util/metric.py`` of DepthAnything/Depth-Anything-V2,
``eval_depth``: ``torch.sqrt(torch.pow(diff_log, 2).mean() - 0.5 * torch.pow(diff_log.mean(), 2))``).
Before this was fixed the metric used lambda = 1 (see ``benchmarks/GEP.md``).

Example:
    >>> import torch
    >>> gt = torch.full((2, 4, 4), 1.0)
    >>> m = depth_metrics(gt * 1.1, gt)
    >>> round(m["abs_rel"], 3), m["delta1"], round(m["silog"], 6)  # a global scale costs sqrt(1 - 0.5) log 1.1
    (0.1, 1.0, 0.067394)
"""

from __future__ import annotations

import torch

from geoalign_rl.geometry.losses import MAX_DEPTH, MIN_DEPTH, valid_mask

__all__ = ["METRICS", "SILOG_LAMBDA", "depth_metrics", "per_image_metrics", "MetricAccumulator", "format_table"]

# The weight of the squared mean log error inside SiLog's square root (DA-V2 eval_depth uses 0.5).
SILOG_LAMBDA = 0.5

# name -> column title, in the paper's order; "higher is better" only for the deltas.
METRICS = {
    "abs_rel": "AbsRel",
    "sq_rel": "SqRel",
    "rmse": "RMSE",
    "rmse_log": "RMSE_log",
    "log10": "log10",
    "silog": "SiLog",
    "delta1": "delta1",
    "delta2": "delta2",
    "delta3": "delta3",
}


def per_image_metrics(
    pred: torch.Tensor,
    target: torch.Tensor,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
    silog_lambda: float = SILOG_LAMBDA,
) -> dict[str, torch.Tensor]:
    """Each metric per image: ``pred``, ``target`` ``[B, H, W]`` metres -> ``{name: [B]}`` (NaN where no valid pixel)."""
    if pred.shape != target.shape:
        raise ValueError(f"pred of shape {tuple(pred.shape)} is invalid: expected the target's shape {tuple(target.shape)}")
    pred = pred.double().clamp(min_depth, max_depth)
    target = target.double()
    mask = valid_mask(target, min_depth, max_depth).flatten(1)  # [B, P]
    p, t = pred.flatten(1), torch.where(mask, target.flatten(1), torch.ones_like(pred.flatten(1)))  # [B, P]
    n = mask.sum(1).double()  # [B]

    def mean(x: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, x, torch.zeros_like(x)).sum(1) / n  # [B]

    ratio = torch.maximum(t / p, p / t)
    d = torch.log(p) - torch.log(t)
    out = {
        "abs_rel": mean((p - t).abs() / t),
        "sq_rel": mean((p - t).square() / t),
        "rmse": mean((p - t).square()).sqrt(),
        "rmse_log": mean(d.square()).sqrt(),
        "log10": mean((torch.log10(p) - torch.log10(t)).abs()),
        "silog": (mean(d.square()) - silog_lambda * mean(d).square()).clamp_min(0).sqrt(),
    }
    for i in (1, 2, 3):
        out[f"delta{i}"] = mean((ratio < 1.25**i).double())
    return out


class MetricAccumulator:
    """Averages per-image metrics over batches (images without valid pixels are skipped and counted)."""

    def __init__(self):
        self.sums = {k: 0.0 for k in METRICS}
        self.images = 0
        self.skipped = 0

    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        m = per_image_metrics(pred, target)
        ok = torch.isfinite(m["abs_rel"])
        self.skipped += int((~ok).sum())
        self.images += int(ok.sum())
        for k in METRICS:
            self.sums[k] += float(m[k][ok].sum())

    def compute(self) -> dict[str, float]:
        if self.images == 0:
            raise ValueError("no image with valid ground-truth pixels was evaluated")
        return {k: v / self.images for k, v in self.sums.items()}


def depth_metrics(pred: torch.Tensor, target: torch.Tensor) -> dict[str, float]:
    """The paper's table for one batch: per-image metrics averaged over images."""
    acc = MetricAccumulator()
    acc.update(pred, target)
    return acc.compute()


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """A Markdown table with one row per model (``{row name: metrics}``) in the paper's column order."""
    head = "| model | " + " | ".join(METRICS.values()) + " |"
    rule = "| --- |" + " ---: |" * len(METRICS)
    lines = [head, rule]
    for name, m in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{m[k]:.4f}" for k in METRICS) + " |")
    return "\n".join(lines)
