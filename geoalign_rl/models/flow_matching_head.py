"""The GR00T-style flow-matching action head: state token, future tokens and noised action tokens
processed by a DiT that cross-attends to ``C = [Z_vlm; Z_geo]``.

Token sequence (GR00T ``FlowmatchingActionHead``)::

    [ state token (1) | learned future tokens (F) | action tokens (H) ]   -> DiT(t, C) -> velocity on the H action positions

Action tokens embed the noised chunk together with a sinusoidal embedding of the discretized flow
time (GR00T's ``MultiEmbodimentActionEncoder``), plus a learned position embedding. The DiT's
adaptive norms see the same discretized time. Training is driven by :mod:`geoalign_rl.models.flow`
(the loss lives in :class:`geoalign_rl.policy.loss.FlowMatchingLoss`); :meth:`FlowMatchingHead.forward`
samples a chunk with ``N_ode`` Euler steps from given initial noise.

State dropout follows GR00T N1.6 (``Gr00tN1d6ActionHead`` in NVIDIA/Isaac-GR00T
``gr00t/model/gr00t_n1d6/gr00t_n1d6.py``): a dropped sample's state token is replaced by a learned
``mask_token`` (initialized ``0.02 * randn``, created only when ``state_dropout > 0``), not zeroed.

Example:
    >>> import torch
    >>> cfg = FlowHeadConfig.from_preset("cpu", width=32, depth=2, num_heads=4, output_dim=32,
    ...                                  num_future_tokens=2)
    >>> head = FlowMatchingHead(cfg, state_dim=6, action_dim=4, horizon=8, context_dim=24)
    >>> state, c = torch.randn(2, 6), torch.randn(2, 5, 24)
    >>> mask = torch.ones(2, 5, dtype=torch.bool)
    >>> head(state, c, mask, noise=torch.zeros(2, 8, 4)).shape
    torch.Size([2, 8, 4])
    >>> head.velocity(torch.randn(2, 8, 4), torch.tensor([3, 900]), state, c, mask).shape
    torch.Size([2, 8, 4])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.models.dit import DiT, sinusoidal_embedding
from geoalign_rl.models.flow import discretize_time, euler_integrate

__all__ = ["FlowHeadConfig", "ActionEncoder", "FlowMatchingHead"]


@dataclass
class FlowHeadConfig(PresetConfig):
    """The flow-matching DiT action head (GR00T N1.6 action head; paper Table "Training and deployment")."""

    # DiT size.
    width: int = 64  # token width inside the DiT (GR00T: 32 heads x 48 = 1536)
    depth: int = 2  # number of DiT blocks (paper: 32-layer DiT)
    num_heads: int = 4  # attention heads per block
    output_dim: int = 64  # DiT output width fed to the action decoder MLP (GR00T: 1024)
    mlp_ratio: float = 4.0  # feed-forward expansion
    interleave_self_attention: bool = True  # odd blocks self-attend instead of cross-attending to C
    # Tokens.
    num_future_tokens: int = 4  # learned GR00T future tokens between the state and action tokens
    # Flow matching.
    num_buckets: int = 1000  # discretization of the flow time fed to the network
    num_inference_steps: int = 4  # N_ode Euler steps at inference (paper: 4)
    beta_alpha: float = 1.5  # GR00T Beta(alpha, beta) time sampler (paper: Beta(1.5, 1.0))
    beta_beta: float = 1.0
    beta_s: float = 0.999  # tau = (s - u) / s
    # Regularization.
    state_dropout: float = 0.0  # probability of dropping the head's state token in training (paper: 0.8)

    PRESETS: ClassVar[dict] = {
        # Paper Table "Training and deployment configuration": 32-layer DiT, 4-step Euler,
        # Beta(1.5, 1.0), state dropout 0.8; widths from GR00T N1.6's action head (1536 / 1024,
        # 32 future tokens).
        "paper": {
            "width": 1536,
            "depth": 32,
            "num_heads": 32,
            "output_dim": 1024,
            "num_future_tokens": 32,
            "state_dropout": 0.8,
        },
        # Trains on a 2-core CPU.
        "cpu": {"width": 64, "depth": 4, "num_heads": 4, "output_dim": 64, "num_future_tokens": 4},
    }

    def __post_init__(self):
        check(self.width > 0 and self.width % self.num_heads == 0, "width", self.width,
              f"a positive multiple of num_heads={self.num_heads}")
        check(self.depth >= 1, "depth", self.depth, "at least 1 DiT block")
        check(self.output_dim > 0, "output_dim", self.output_dim, "a positive integer")
        check(self.num_future_tokens >= 0, "num_future_tokens", self.num_future_tokens, ">= 0")
        check(self.num_buckets >= 1, "num_buckets", self.num_buckets, "at least 1")
        check(self.num_inference_steps >= 1, "num_inference_steps", self.num_inference_steps, ">= 1")
        check(self.beta_alpha > 0 and self.beta_beta > 0, "beta_alpha/beta_beta",
              (self.beta_alpha, self.beta_beta), "positive Beta parameters")
        check(0.0 < self.beta_s <= 1.0, "beta_s", self.beta_s, "a value in (0, 1]")
        check(0.0 <= self.state_dropout < 1.0, "state_dropout", self.state_dropout, "a probability in [0, 1)")


class ActionEncoder(nn.Module):
    """Embeds noised actions with the flow time: ``W3 swish(W2 [W1 a; sin(t)])`` (GR00T)."""

    def __init__(self, action_dim: int, width: int):
        super().__init__()
        self.width = width
        self.w1 = nn.Linear(action_dim, width)
        self.w2 = nn.Linear(2 * width, width)
        self.w3 = nn.Linear(width, width)

    def forward(self, actions: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        a = self.w1(actions)  # [B, H, D]
        tau = sinusoidal_embedding(t, self.width)  # [B, D]
        tau = tau[:, None].expand_as(a)  # [B, H, D]
        x = nn.functional.silu(self.w2(torch.cat([a, tau], dim=-1)))  # [B, H, D]
        return self.w3(x)  # [B, H, D]


class FlowMatchingHead(nn.Module):
    """Predicts the flow velocity of an action chunk and samples chunks by Euler integration."""

    def __init__(self, config: FlowHeadConfig, state_dim: int, action_dim: int, horizon: int, context_dim: int):
        super().__init__()
        self.config = config
        self.action_dim = action_dim
        self.horizon = horizon
        D = config.width
        self.state_encoder = nn.Sequential(nn.Linear(state_dim, D), nn.SiLU(), nn.Linear(D, D))
        self.action_encoder = ActionEncoder(action_dim, D)
        self.future_tokens = nn.Parameter(torch.zeros(config.num_future_tokens, D))
        # GR00T N1.6: the learned token that replaces a dropped state token (absent without state dropout).
        self.mask_token = nn.Parameter(torch.zeros(1, 1, D)) if config.state_dropout > 0 else None
        self.action_pos = nn.Parameter(torch.zeros(horizon, D))
        self.context_norm = nn.LayerNorm(context_dim)
        self.dit = DiT(
            width=D,
            depth=config.depth,
            num_heads=config.num_heads,
            context_dim=context_dim,
            output_dim=config.output_dim,
            mlp_ratio=config.mlp_ratio,
            interleave_self_attention=config.interleave_self_attention,
        )
        self.action_decoder = nn.Sequential(
            nn.Linear(config.output_dim, config.output_dim), nn.SiLU(), nn.Linear(config.output_dim, action_dim)
        )
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Small-normal learned tokens (GR00T's ``0.02 * randn`` mask token); the DiT initializes itself."""
        nn.init.normal_(self.future_tokens, std=0.02)
        nn.init.normal_(self.action_pos, std=0.02)
        if self.mask_token is not None:
            nn.init.normal_(self.mask_token, std=0.02)

    def velocity(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        state: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor | None = None,
        state_keep: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Velocity ``v_theta(x_tau, s, C, tau)`` on the action positions; ``t`` are integer buckets ``[B]``.

        In training, state dropout replaces the state token by the learned ``mask_token`` where
        ``state_keep [B]`` (bool) is False (GR00T N1.6); without ``state_keep`` it is drawn here from
        the global RNG.
        """
        B = x.shape[0]
        s = self.state_encoder(state)[:, None]  # [B, 1, D]
        if self.training and self.config.state_dropout > 0:
            if state_keep is None:
                state_keep = torch.rand(B, device=s.device) >= self.config.state_dropout  # [B]
            keep = state_keep.to(device=s.device, dtype=torch.bool).reshape(B, 1, 1)  # [B, 1, 1]
            s = torch.where(keep, s, self.mask_token.to(s.dtype))  # [B, 1, D] dropped state tokens are the mask token
        f = self.future_tokens.expand(B, -1, -1)  # [B, F, D]
        a = self.action_encoder(x, t) + self.action_pos  # [B, H, D]
        tokens = torch.cat([s, f, a], dim=1)  # [B, 1 + F + H, D]
        c = self.context_norm(context)  # [B, L, d_v]
        out = self.dit(tokens, t, c, context_mask)  # [B, 1 + F + H, output_dim]
        return self.action_decoder(out[:, -self.horizon :])  # [B, H, A]

    def forward(
        self,
        state: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Samples a chunk ``[B, H, A]`` from ``noise`` (Gaussian when ``None``) with ``N_ode`` Euler steps."""
        B = state.shape[0]
        if noise is None:
            noise = torch.randn(B, self.horizon, self.action_dim, device=state.device, dtype=state.dtype)
        expected = (B, self.horizon, self.action_dim)
        if tuple(noise.shape) != expected:
            raise ValueError(f"initial noise has shape {tuple(noise.shape)}: expected {expected} (batch, horizon, action_dim)")
        buckets = self.config.num_buckets

        def field(x: torch.Tensor, t: float) -> torch.Tensor:
            tb = discretize_time(torch.full((B,), t, device=x.device), buckets)  # [B]
            return self.velocity(x, tb, state, context, context_mask)  # [B, H, A]

        return euler_integrate(field, noise, self.config.num_inference_steps)  # [B, H, A]
