"""``ObjectPoseReadout``: the task objects' poses read off the semantic tokens (an auxiliary target).

Behaviour cloning with proprioception learns to copy its joint state (Wen et al., NeurIPS 2020,
"Fighting copycat agents"): once the arm moves, the state says where the demonstration goes, and
the first move, the only one the images must decide, is never learned (``geoalign policy reliance``
shows it on this project's pixel policies). The oracle-state policy of the learning ladder does not
have the problem: the objects' poses are in its state. This readout gives a pixel policy the same
input without privileged information at run time: learned queries cross-attend to the semantic
tokens ``Z_vlm``, an MLP maps them to the objects' poses (normalized), training regresses that on
the demonstration's privileged poses (ALOHA's ``oracle`` entries), and the action head reads the
prediction, detached, beside the joint state, as the oracle policy reads the true poses. Privileged
poses as an auxiliary training target follow the asymmetric-information recipes of robot learning
(e.g. Pinto et al. 2018, asymmetric actor-critic; Chen et al. 2019, "Learning by cheating").

The normalization statistics (``mean``, ``std``, one per pose entry) are buffers fitted once on the
training demonstrations (:meth:`fit`), so a saved policy carries them.

Example:
    >>> import torch
    >>> readout = ObjectPoseReadout(d_v=16, pose_dim=5, num_heads=2)
    >>> tokens, mask = torch.randn(3, 10, 16), torch.ones(3, 10, dtype=torch.bool)
    >>> readout(tokens, mask).shape  # normalized poses
    torch.Size([3, 5])
    >>> readout.fit(torch.randn(100, 5) * 0.1 + 0.3)
    >>> poses = torch.full((2, 5), 0.3)
    >>> torch.allclose(readout.denormalize(readout.normalize(poses)), poses, atol=1e-6)
    True
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ObjectPoseReadout", "PoseNormalization"]


class PoseNormalization(nn.Module):
    """The pose normalization every object-pose readout carries: buffers ``mean`` and ``std`` (one per
    pose entry), fitted once on the training demonstrations (:meth:`fit`), so a saved policy keeps them."""

    def __init__(self, pose_dim: int):
        super().__init__()
        if pose_dim < 1:
            raise ValueError(f"pose_dim={pose_dim} is invalid: expected at least one pose entry")
        self.pose_dim = pose_dim
        self.register_buffer("mean", torch.zeros(pose_dim))
        self.register_buffer("std", torch.ones(pose_dim))

    @torch.no_grad()
    def fit(self, poses: torch.Tensor, eps: float = 1e-3) -> None:
        """Sets the normalization from ``poses [N, pose_dim]`` (a constant entry keeps std ``eps``)."""
        poses = poses.reshape(-1, self.pose_dim).float()
        if not torch.isfinite(poses).all():
            raise ValueError(f"{type(self).__name__}.fit got non-finite poses: expected the demonstrations' finite poses")
        self.mean.copy_(poses.mean(0))
        self.std.copy_(poses.std(0, unbiased=False).clamp_min(eps))

    def normalize(self, poses: torch.Tensor) -> torch.Tensor:
        """Raw poses ``[*B, pose_dim]`` -> the readout's normalized targets."""
        return (poses - self.mean) / self.std

    def denormalize(self, poses_n: torch.Tensor) -> torch.Tensor:
        """Normalized predictions ``[*B, pose_dim]`` -> poses in the store's units (metres, quaternion, cos/sin)."""
        return poses_n * self.std + self.mean


class ObjectPoseReadout(PoseNormalization):
    """``(Z_vlm [B, L, d_v], mask [B, L]) -> poses [B, pose_dim]`` (normalized by the fitted statistics).

    Args:
        d_v: width of the semantic tokens.
        pose_dim: number of pose entries predicted (ALOHA's oracle layout: 13 per free object).
        num_queries: learned queries pooling the tokens (concatenated before the MLP).
        num_heads: attention heads of the pooling.
    """

    def __init__(self, d_v: int, pose_dim: int, num_queries: int = 4, num_heads: int = 4):
        super().__init__(pose_dim)
        if d_v % num_heads:
            raise ValueError(f"d_v={d_v} is not divisible by num_heads={num_heads}")
        self.queries = nn.Parameter(0.02 * torch.randn(num_queries, d_v))
        self.attention = nn.MultiheadAttention(d_v, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(d_v)
        self.mlp = nn.Sequential(nn.Linear(num_queries * d_v, 4 * d_v), nn.GELU(), nn.Linear(4 * d_v, pose_dim))

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B = tokens.shape[0]
        q = self.queries.expand(B, -1, -1)  # [B, Q, d_v]
        pooled, _ = self.attention(q, tokens, tokens, key_padding_mask=~mask, need_weights=False)  # [B, Q, d_v]
        return self.mlp(self.norm(pooled).flatten(1))  # [B, pose_dim]
