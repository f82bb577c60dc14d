"""The SiLog depth loss of the paper's geometry post-training, on valid ground-truth pixels.

Paper, Implementation Details, "Geometry-feature supervision protocol": with ``d_p = log D_p - log D^_p``
over the valid pixels ``Omega`` (ground truth within ``0.001 <= D <= 20`` m),

    L_dep = sqrt( mean_Omega(d_p^2) - lambda * mean_Omega(d_p)^2 ),   lambda = 0.5.

The prediction is clamped away from 0 (``min_pred``) before the log. Means are taken over all valid
pixels of the batch (the official Depth Anything V2 metric fine-tuning does the same).

Example:
    >>> import torch
    >>> gt = torch.full((1, 4, 4), 2.0)
    >>> round(float(silog_loss(gt, gt)), 4)
    0.0
    >>> round(float(silog_loss(gt * 2, gt)), 4)  # a global scale error costs sqrt(1 - lambda) |log 2|
    0.4901
"""

from __future__ import annotations

import torch

__all__ = ["silog_loss", "valid_mask", "MIN_DEPTH", "MAX_DEPTH"]

MIN_DEPTH = 0.001  # metres (Table "Geometry post-training configuration", depth range)
MAX_DEPTH = 20.0


def valid_mask(target: torch.Tensor, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> torch.Tensor:
    """True where the ground truth is finite and within ``[min_depth, max_depth]``."""
    return torch.isfinite(target) & (target >= min_depth) & (target <= max_depth)


def silog_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor | None = None,
    lam: float = 0.5,
    min_pred: float = 1e-3,
) -> torch.Tensor:
    """SiLog loss of ``pred`` against ``target`` (both ``[B, H, W]`` metres) over ``mask`` (default: valid GT)."""
    if pred.shape != target.shape:
        raise ValueError(f"pred of shape {tuple(pred.shape)} is invalid: expected the target's shape {tuple(target.shape)}")
    mask = valid_mask(target) if mask is None else mask
    if not mask.any():
        raise ValueError("no valid ground-truth pixel in the batch: expected depths within [0.001, 20] m")
    d = torch.log(pred.float()[mask].clamp_min(min_pred)) - torch.log(target.float()[mask])  # [n_valid]
    return torch.sqrt((d.square().mean() - lam * d.mean().square()).clamp_min(1e-12))
