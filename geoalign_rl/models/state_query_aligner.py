"""State-guided spatial alignment: proprioceptive-state queries cross-attend to the GEP grid.

The paper's "State-Guided Spatial Alignment" (Method), with ``K`` query slots::

    h     = LN(E_s(s))                                   # [B, d_h]
    Q     = reshape(W_q h, K, d_g) + P_q                 # [B, K, d_g]
    G_bar = Q + MHA(LN(Q), LN(Phi), LN(Phi))             # [B, K, d_g]
    G     = G_bar + FFN(LN(G_bar))                       # [B, K, d_g]
    Z_geo = W_z LN(G)                                    # [B, K, d_v]

``query_source`` selects the geometry-path ablations with everything else unchanged:

* ``"state"`` (GeoAlign): the equations above.
* ``"learned"`` (w/o state queries): ``Q = P_q``, learned slots only.
* ``"pooled"`` (w/o spatial querying): the cross-attention is replaced by global average pooling,
  ``G_bar = P_q + W_p mean_l(LN(Phi_l))`` (static tokens: the same for every state), followed by the
  same FFN and projection. Its "attention" is the uniform weight ``1 / L_g`` that the pooling is.

Example:
    >>> import torch
    >>> cfg = AlignerConfig(num_queries=4, num_heads=2, state_hidden=16)
    >>> aligner = StateQueryAligner(cfg, state_dim=6, d_g=8, d_v=12, num_views=2, grid_size=(3, 3))
    >>> z, attn = aligner(torch.randn(5, 2 * 3 * 3, 8), torch.randn(5, 6))
    >>> z.shape, attn.shape
    (torch.Size([5, 4, 12]), torch.Size([5, 2, 4, 2, 3, 3]))
    >>> bool(torch.allclose(attn.sum(dim=(-3, -2, -1)), torch.ones(5, 2, 4)))
    True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from geoalign_rl.config import PresetConfig, check

__all__ = ["AlignerConfig", "StateQueryAligner", "QUERY_SOURCES"]

QUERY_SOURCES = ("state", "learned", "pooled")


@dataclass
class AlignerConfig(PresetConfig):
    """The state-query aligner (paper Method "State-Guided Spatial Alignment" and Appendix
    "GEP feature branch details": 8 query tokens, 8 heads)."""

    num_queries: int = 8  # K compact geometry tokens
    num_heads: int = 8  # attention heads of the cross-attention
    state_hidden: int = 256  # d_h, width of the state embedding h = LN(E_s(s)) (not given in the paper)
    ffn_ratio: float = 4.0  # FFN hidden width = ffn_ratio * d_g
    dropout: float = 0.0  # attention dropout

    PRESETS: ClassVar[dict] = {
        # K = 8 queries, 8 heads (Appendix "GEP feature branch details").
        "paper": {"num_queries": 8, "num_heads": 8, "state_hidden": 256},
        # CPU: the paper's 8 queries, but 4 heads of 16 dims at d_v = 64 instead of 8 heads of 8: the
        # first ablation (benchmarks/RESULTS.md) ran with 4 and its pinned config stays resumable.
        "cpu": {"num_queries": 8, "num_heads": 4, "state_hidden": 64},
    }

    def __post_init__(self):
        check(self.num_queries >= 1, "num_queries", self.num_queries, "at least 1 query slot")
        check(self.num_heads >= 1, "num_heads", self.num_heads, "at least 1 head")
        check(self.state_hidden >= 1, "state_hidden", self.state_hidden, "a positive width")
        check(self.ffn_ratio > 0, "ffn_ratio", self.ffn_ratio, "a positive ratio")
        check(0.0 <= self.dropout < 1.0, "dropout", self.dropout, "a probability in [0, 1)")


class StateQueryAligner(nn.Module):
    """Maps the geometry grid ``Phi [B, L_g, d_g]`` and state ``s [B, S]`` to ``Z_geo [B, K, d_v]``
    and the attention weights ``[B, heads, K, V, h, w]``."""

    def __init__(
        self,
        config: AlignerConfig,
        state_dim: int,
        d_g: int,
        d_v: int,
        num_views: int,
        grid_size: tuple[int, int],
        query_source: str = "state",
    ):
        super().__init__()
        if query_source not in QUERY_SOURCES:
            raise ValueError(f"query_source={query_source!r} is invalid: expected one of {QUERY_SOURCES}")
        if d_g % config.num_heads:
            raise ValueError(f"d_g={d_g} is not divisible by num_heads={config.num_heads}")
        self.config = config
        self.query_source = query_source
        self.num_views = num_views
        self.grid_size = tuple(grid_size)
        K, H = config.num_queries, config.num_heads
        self.query_pos = nn.Parameter(torch.zeros(K, d_g))  # P_q
        if query_source == "state":
            self.state_encoder = nn.Sequential(  # E_s
                nn.Linear(state_dim, config.state_hidden), nn.GELU(), nn.Linear(config.state_hidden, config.state_hidden)
            )
            self.state_norm = nn.LayerNorm(config.state_hidden)
            self.query_proj = nn.Linear(config.state_hidden, K * d_g)  # W_q
        self.norm_q = nn.LayerNorm(d_g)
        self.norm_kv = nn.LayerNorm(d_g)
        if query_source == "pooled":
            self.pool_proj = nn.Linear(d_g, d_g)  # W_p
        else:
            self.attn = nn.MultiheadAttention(d_g, H, dropout=config.dropout, batch_first=True)
        hidden = int(config.ffn_ratio * d_g)
        self.norm_ffn = nn.LayerNorm(d_g)
        self.ffn = nn.Sequential(nn.Linear(d_g, hidden), nn.GELU(), nn.Linear(hidden, d_g))
        self.norm_out = nn.LayerNorm(d_g)
        self.out_proj = nn.Linear(d_g, d_v)  # W_z
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Small-normal query slots and state-to-query projection; torch defaults elsewhere."""
        nn.init.normal_(self.query_pos, std=0.02)
        if self.query_source == "state":
            nn.init.normal_(self.query_proj.weight, std=0.02)
            nn.init.zeros_(self.query_proj.bias)

    def queries(self, state: torch.Tensor) -> torch.Tensor:
        """The query slots ``Q [B, K, d_g]`` (state-generated, or the learned ``P_q`` alone)."""
        B = state.shape[0]
        if self.query_source != "state":
            return self.query_pos.expand(B, -1, -1)  # [B, K, d_g]
        h = self.state_norm(self.state_encoder(state))  # [B, d_h]
        q = self.query_proj(h).view(B, *self.query_pos.shape)  # [B, K, d_g]
        return q + self.query_pos  # [B, K, d_g]

    def cross_attention(self, q: torch.Tensor, kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``self.attn(q, kv, kv)`` (``nn.MultiheadAttention``, its weights per head) with the key and value
        projections moved onto the ``K`` queries: ``q_h . (W_k x + b_k) = (q_h W_k) . x + q_h . b_k`` and
        ``sum_j a_j (W_v x_j + b_v) = W_v (sum_j a_j x_j) + b_v sum_j a_j``. Projecting the ``L`` grid tokens
        costs ``2 L d_g^2`` multiply-adds per sample, this ``2 K d_g^2 + 2 H K L d_g``: 7x fewer at the cpu
        preset (``K = 8``, ``H = 4``, ``L = 512``, ``d_g = 256``), 4x at the paper's. The same math up to
        float round-off (``tests/models/test_state_query_aligner.py`` checks it against ``nn.MultiheadAttention``).

        ``q [B, K, E]``, ``kv [B, L, E]`` -> output ``[B, K, E]``, attention ``[B, H, K, L]``.
        """
        mha = self.attn
        B, K, E = q.shape
        H = mha.num_heads
        d = E // H
        w_q, w_k, w_v = mha.in_proj_weight.chunk(3)  # [E, E] each
        b_q, b_k, b_v = mha.in_proj_bias.chunk(3)  # [E] each
        qh = F.linear(q, w_q, b_q).view(B, K, H, d).transpose(1, 2) * d**-0.5  # [B, H, K, d] scaled queries
        # einsum: one [H, B*K, .] product per head (matmul would copy the weights out to every sample)
        q_k = torch.einsum("bhkd,hde->bhke", qh, w_k.view(H, d, E))  # [B, H, K, E] queries in the grid's space
        logits = torch.matmul(q_k.reshape(B, H * K, E), kv.transpose(1, 2)).view(B, H, K, -1)  # [B, H, K, L]
        logits = logits + torch.matmul(qh, b_k.view(H, d, 1))  # [B, H, K, L] + [B, H, K, 1] key bias
        attn = torch.softmax(logits, dim=-1)  # [B, H, K, L]
        if self.training and mha.dropout > 0:
            attn = F.dropout(attn, p=mha.dropout)  # [B, H, K, L] as nn.MultiheadAttention
        pooled = torch.matmul(attn.reshape(B, H * K, -1), kv).view(B, H, K, E)  # [B, H, K, E] sum_j a_j x_j
        heads = torch.einsum("bhke,hde->bhkd", pooled, w_v.view(H, d, E))  # [B, H, K, d]
        heads = heads + b_v.view(H, 1, d) * attn.sum(-1, keepdim=True)  # [B, H, K, d] value bias
        out = mha.out_proj(heads.transpose(1, 2).reshape(B, K, E))  # [B, K, E]
        return out, attn

    def forward(self, phi: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, L, _ = phi.shape
        V, (h, w) = self.num_views, self.grid_size
        if L != V * h * w:
            raise ValueError(f"geometry grid has {L} tokens: expected num_views * h * w = {V} * {h} * {w} = {V * h * w}")
        K, H = self.config.num_queries, self.config.num_heads
        q = self.queries(state)  # [B, K, d_g]
        kv = self.norm_kv(phi)  # [B, L, d_g]
        if self.query_source == "pooled":
            g_bar = q + self.pool_proj(kv.mean(dim=1, keepdim=True))  # [B, K, d_g] static tokens
            attn = torch.full((B, H, K, L), 1.0 / L, device=phi.device, dtype=phi.dtype)  # [B, H, K, L]
        else:
            a, attn = self.cross_attention(self.norm_q(q), kv)  # [B, K, d_g], [B, H, K, L]
            g_bar = q + a  # [B, K, d_g]
        g = g_bar + self.ffn(self.norm_ffn(g_bar))  # [B, K, d_g]
        z = self.out_proj(self.norm_out(g))  # [B, K, d_v]
        return z, attn.reshape(B, H, K, V, h, w)  # [B, K, d_v], [B, H, K, V, h, w]
