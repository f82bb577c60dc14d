"""The diffusion transformer (DiT) of the GR00T-style flow-matching action head.

Blocks follow GR00T's ``DiT``: adaptive LayerNorm conditioned on the flow-time embedding before
attention, cross-attention to the conditioning context ``C`` (with a key-padding mask) in even
blocks and self-attention in odd blocks (``interleave_self_attention``), a GELU feed-forward, and an
adaptive output norm. Attention uses :func:`torch.nn.functional.scaled_dot_product_attention`.

Example:
    >>> import torch
    >>> dit = DiT(width=32, depth=2, num_heads=4, context_dim=24, output_dim=16)
    >>> x, t = torch.randn(2, 5, 32), torch.tensor([0, 999])
    >>> c, mask = torch.randn(2, 7, 24), torch.ones(2, 7, dtype=torch.bool)
    >>> dit(x, t, c, mask).shape
    torch.Size([2, 5, 16])
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["sinusoidal_embedding", "TimestepEncoder", "Attention", "AdaLayerNorm", "DiTBlock", "DiT"]


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """``[cos(t w_i), sin(t w_i)]`` features of ``t`` (any shape) with geometric frequencies: ``[*t, dim]``."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float().unsqueeze(-1) * freqs  # [*t, half]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # [*t, 2 * half]
    if dim % 2:
        emb = F.pad(emb, (0, 1))  # [*t, dim]
    return emb


class TimestepEncoder(nn.Module):
    """Sinusoidal embedding of the discretized flow time followed by an MLP (DiT's t-embedder)."""

    def __init__(self, width: int, frequency_dim: int = 256):
        super().__init__()
        self.frequency_dim = frequency_dim
        self.mlp = nn.Sequential(nn.Linear(frequency_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        freq = sinusoidal_embedding(t, self.frequency_dim)  # [B, F]
        return self.mlp(freq)  # [B, D]


class Attention(nn.Module):
    """Multi-head attention with separate query and key/value widths (self- or cross-attention)."""

    def __init__(self, width: int, num_heads: int, kv_dim: int | None = None):
        super().__init__()
        if width % num_heads:
            raise ValueError(f"width={width} is not divisible by num_heads={num_heads}")
        kv_dim = width if kv_dim is None else kv_dim
        self.num_heads = num_heads
        self.q = nn.Linear(width, width)
        self.k = nn.Linear(kv_dim, width)
        self.v = nn.Linear(kv_dim, width)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, kv: torch.Tensor, kv_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, N, D = x.shape
        L = kv.shape[1]
        q = self.q(x).view(B, N, self.num_heads, -1).transpose(1, 2)  # [B, h, N, D/h]
        k = self.k(kv).view(B, L, self.num_heads, -1).transpose(1, 2)  # [B, h, L, D/h]
        v = self.v(kv).view(B, L, self.num_heads, -1).transpose(1, 2)  # [B, h, L, D/h]
        mask = None if kv_mask is None else kv_mask[:, None, None, :]  # [B, 1, 1, L] True = attend
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # [B, h, N, D/h]
        y = y.transpose(1, 2).reshape(B, N, D)  # [B, N, D]
        return self.out(y)  # [B, N, D]


class AdaLayerNorm(nn.Module):
    """LayerNorm whose scale and shift are regressed from the time embedding (GR00T ``AdaLayerNorm``)."""

    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))

    def forward(self, x: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
        scale, shift = self.modulation(temb).chunk(2, dim=-1)  # [B, D] each
        return self.norm(x) * (1 + scale[:, None]) + shift[:, None]  # [B, N, D]


class DiTBlock(nn.Module):
    """AdaLN -> attention (cross to ``C`` or self) -> LN -> GELU feed-forward, both residual."""

    def __init__(self, width: int, num_heads: int, context_dim: int | None, mlp_ratio: float = 4.0):
        super().__init__()
        self.cross = context_dim is not None
        self.norm1 = AdaLayerNorm(width)
        self.attn = Attention(width, num_heads, kv_dim=context_dim)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        hidden = int(width * mlp_ratio)
        self.ff = nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width))

    def forward(
        self,
        x: torch.Tensor,
        temb: torch.Tensor,
        context: torch.Tensor | None = None,
        context_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        h = self.norm1(x, temb)  # [B, N, D]
        if self.cross:
            x = x + self.attn(h, context, context_mask)  # [B, N, D] cross-attention to C
        else:
            x = x + self.attn(h, h)  # [B, N, D] self-attention
        x = x + self.ff(self.norm2(x))  # [B, N, D]
        return x


class DiT(nn.Module):
    """A stack of :class:`DiTBlock` (cross-attention in even blocks, self-attention in odd ones if
    ``interleave_self_attention``) with an adaptive output norm and a projection to ``output_dim``."""

    def __init__(
        self,
        width: int,
        depth: int,
        num_heads: int,
        context_dim: int,
        output_dim: int,
        mlp_ratio: float = 4.0,
        interleave_self_attention: bool = True,
    ):
        super().__init__()
        self.time_embed = TimestepEncoder(width)
        self.blocks = nn.ModuleList(
            DiTBlock(
                width,
                num_heads,
                None if (interleave_self_attention and i % 2 == 1) else context_dim,
                mlp_ratio,
            )
            for i in range(depth)
        )
        self.norm_out = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.modulation_out = nn.Linear(width, 2 * width)
        self.proj_out = nn.Linear(width, output_dim)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears, and zero adaptive modulations so every block starts as a plain LN block."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        for block in self.blocks:
            nn.init.zeros_(block.norm1.modulation[-1].weight)
            nn.init.zeros_(block.norm1.modulation[-1].bias)
        nn.init.zeros_(self.modulation_out.weight)
        nn.init.zeros_(self.modulation_out.bias)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        temb = self.time_embed(t)  # [B, D]
        for block in self.blocks:
            x = block(x, temb, context, context_mask)  # [B, N, D]
        shift, scale = self.modulation_out(F.silu(temb)).chunk(2, dim=-1)  # [B, D] each
        x = self.norm_out(x) * (1 + scale[:, None]) + shift[:, None]  # [B, N, D]
        return self.proj_out(x)  # [B, N, output_dim]
