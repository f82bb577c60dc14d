"""Stateless flow-matching math: noise, the GR00T Beta time sampler, interpolation, Euler integration.

Conventions follow the GR00T flow-matching action head (and the paper's "Action Generation and
Training"): flow time ``tau`` runs from 0 (pure noise) to 1 (data),
``x_tau = (1 - tau) * eps + tau * A`` and the target velocity is ``A - eps``. The network sees
``tau`` discretized into ``num_buckets`` integer buckets.

Example:
    >>> import torch
    >>> g = torch.Generator().manual_seed(0)
    >>> tau = sample_beta_time(4, generator=g)
    >>> tau.shape, bool(((tau > -0.01) & (tau <= 1.0)).all())
    (torch.Size([4]), True)
    >>> discretize_time(torch.tensor([0.0, 0.5, 0.9999, 1.0]), 1000).tolist()
    [0, 500, 999, 999]
    >>> # a constant velocity field is integrated exactly by Euler
    >>> x1 = euler_integrate(lambda x, t: torch.ones_like(x), torch.zeros(2, 3), num_steps=4)
    >>> x1.tolist()
    [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
"""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = [
    "sample_noise",
    "sample_beta_time",
    "discretize_time",
    "interpolate",
    "target_velocity",
    "masked_flow_loss",
    "euler_integrate",
]


def sample_noise(
    shape: tuple[int, ...] | torch.Size,
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Standard Gaussian noise ``eps ~ N(0, I)`` of ``shape``."""
    return torch.randn(tuple(shape), generator=generator, device=device, dtype=dtype)


def sample_beta_time(
    batch_size: int,
    *,
    alpha: float = 1.5,
    beta: float = 1.0,
    s: float = 0.999,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """GR00T's flow-time sampler: ``tau = (s - u) / s`` with ``u ~ Beta(alpha, beta)``, shape ``[B]``.

    With the paper's Beta(1.5, 1.0) and ``s = 0.999`` the mass leans toward small ``tau`` (noisy
    inputs). ``tau`` lies in ``[(s - 1) / s, 1]``: at most 0.1% below zero, as in GR00T.

    The Beta draw uses two Gamma draws (``u = X / (X + Y)``) so that a ``generator`` can be passed,
    which :class:`torch.distributions.Beta` does not support.
    """
    if alpha <= 0 or beta <= 0:
        raise ValueError(f"Beta parameters must be positive, got alpha={alpha}, beta={beta}")
    if not 0.0 < s <= 1.0:
        raise ValueError(f"s={s} is invalid: expected 0 < s <= 1")
    x = torch._standard_gamma(torch.full((batch_size,), float(alpha)), generator=generator)
    y = torch._standard_gamma(torch.full((batch_size,), float(beta)), generator=generator)
    u = x / (x + y)
    return ((s - u) / s).to(device=device)


def discretize_time(tau: torch.Tensor, num_buckets: int) -> torch.Tensor:
    """Integer time bucket ``floor(tau * num_buckets)`` clamped to ``[0, num_buckets - 1]`` (long)."""
    return (tau * num_buckets).floor().clamp(0, num_buckets - 1).long()


def interpolate(noise: torch.Tensor, actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``x_tau = (1 - tau) * eps + tau * A``; ``tau`` is ``[B]`` and broadcasts over the chunk."""
    t = tau.reshape(-1, *([1] * (actions.dim() - 1)))  # [B, 1, 1]
    return (1.0 - t) * noise + t * actions


def target_velocity(noise: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The flow-matching regression target ``v* = A - eps``."""
    return actions - noise


def masked_flow_loss(
    velocity: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """``sum(m * (v - v*)^2) / sum(m)``, the GR00T action-mask normalization (scalar).

    ``mask`` is ``[B, H, A]`` or ``[B, H]`` (broadcast over action dims), 1 where the entry counts;
    ``None`` counts everything.
    """
    err = (velocity - target) ** 2  # [B, H, A]
    if mask is None:
        return err.mean()
    mask = mask.to(err.dtype)
    if mask.dim() == err.dim() - 1:
        mask = mask.unsqueeze(-1).expand_as(err)  # [B, H, A]
    total = mask.sum()
    if total <= 0:
        raise ValueError("the action mask selects no entry: every chunk step is padding")
    return (err * mask).sum() / total


def euler_integrate(
    velocity_fn: Callable[[torch.Tensor, float], torch.Tensor],
    x0: torch.Tensor,
    num_steps: int,
) -> torch.Tensor:
    """Integrates ``dx/dt = velocity_fn(x, t)`` from ``t = 0`` to ``1`` with ``num_steps`` Euler steps.

    ``velocity_fn`` receives the current sample and the continuous time ``t = k / num_steps`` of
    step ``k`` (GR00T's inference loop).
    """
    if num_steps < 1:
        raise ValueError(f"num_steps={num_steps} is invalid: expected at least 1 Euler step")
    dt = 1.0 / num_steps
    x = x0
    for k in range(num_steps):
        x = x + dt * velocity_fn(x, k / num_steps)
    return x
