"""DINOv2 ViT-S/14, the encoder of Depth Anything V2-Small, written for this project.

Same function and the same parameter names as the official implementation (``pretrained.*`` in a
``depth_anything_v2_vits.pth`` once wrapped by :class:`~geoalign_rl.models.depth_anything_v2.DepthAnythingV2`):
patch embedding (14x14 conv), a class token, learned position embeddings for a 37x37 grid
(bicubically interpolated for other input sizes, exactly as DINOv2 does, including its 0.1 offset),
12 pre-norm blocks with LayerScale, and a final LayerNorm. Attention goes through
:func:`torch.nn.functional.scaled_dot_product_attention`.

:meth:`DINOv2.forward_taps` runs only as many blocks as the deepest requested tap, which is what lets
the GEP feature path stop after block 5.

Example:
    >>> import torch
    >>> vit = DINOv2()
    >>> taps = vit.forward_taps(torch.zeros(1, 3, 28, 28), taps=(2, 5))
    >>> [tuple(t.shape) for t in taps]
    [(1, 4, 384), (1, 4, 384)]
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["DINOv2", "Block", "Attention", "Mlp", "LayerScale", "PatchEmbed"]


class PatchEmbed(nn.Module):
    """Non-overlapping ``patch_size`` patches -> ``embed_dim`` tokens (one strided conv)."""

    def __init__(self, patch_size: int = 14, in_chans: int = 3, embed_dim: int = 384):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.proj(x)  # [B, D, H/14, W/14]
        return x.flatten(2).transpose(1, 2)  # [B, N, D]


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection, computed by SDPA."""

    def __init__(self, dim: int = 384, num_heads: int = 6):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=True)
        self.proj = nn.Linear(dim, dim, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads)  # [B, N, 3, h, C/h]
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # 3 x [B, h, N, C/h]
        x = F.scaled_dot_product_attention(q, k, v)  # [B, h, N, C/h]
        x = x.transpose(1, 2).reshape(B, N, C)  # [B, N, C]
        return self.proj(x)  # [B, N, C]


class Mlp(nn.Module):
    """Two-layer GELU MLP (hidden width ``4 * dim``)."""

    def __init__(self, dim: int = 384, hidden: int = 1536):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))  # [B, N, dim]


class LayerScale(nn.Module):
    """Per-channel learned scale ``gamma`` on a residual branch."""

    def __init__(self, dim: int = 384, init_value: float = 1.0):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma  # [B, N, dim]


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1 x))``, then ``x + ls2(mlp(norm2 x))``."""

    def __init__(self, dim: int = 384, num_heads: int = 6, mlp_ratio: int = 4):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.ls2 = LayerScale(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))  # [B, N, dim]
        return x + self.ls2(self.mlp(self.norm2(x)))  # [B, N, dim]


class DINOv2(nn.Module):
    """DINOv2 ViT (defaults: ViT-S/14, 384 wide, 12 blocks, 6 heads, trained at 518x518).

    Args:
        embed_dim: token width.
        depth: number of blocks.
        num_heads: attention heads per block.
        patch_size: patch side in pixels.
        train_size: image side the position embeddings were learned for (518 -> a 37x37 grid).
    """

    def __init__(
        self,
        embed_dim: int = 384,
        depth: int = 12,
        num_heads: int = 6,
        patch_size: int = 14,
        train_size: int = 518,
    ):
        super().__init__()
        self.embed_dim = embed_dim
        self.patch_size = patch_size
        self.base_grid = train_size // patch_size
        self.interpolate_offset = 0.1  # DINOv2's work-around for float error in the interpolation
        self.patch_embed = PatchEmbed(patch_size, 3, embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, self.base_grid**2 + 1, embed_dim))
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))  # unused at inference, kept for the layout
        self.blocks = nn.ModuleList(Block(embed_dim, num_heads) for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim, eps=1e-6)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """DINOv2's init: truncated-normal linears and position embeddings, tiny class token."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def interpolate_pos_embed(self, grid_h: int, grid_w: int) -> torch.Tensor:
        """Position embeddings ``[1, 1 + grid_h * grid_w, D]`` for a ``grid_h x grid_w`` patch grid.

        Bicubic interpolation of the learned 37x37 grid, with DINOv2's ``scale_factor`` call and
        0.1 offset (not a plain ``size=`` call), so the result is bit-compatible with the official code.
        """
        if grid_h == grid_w == self.base_grid:
            return self.pos_embed
        pos = self.pos_embed.float()
        cls_pos, patch_pos = pos[:, :1], pos[:, 1:]  # [1, 1, D], [1, 37*37, D]
        n = self.base_grid
        scale = ((grid_h + self.interpolate_offset) / n, (grid_w + self.interpolate_offset) / n)
        patch_pos = patch_pos.reshape(1, n, n, self.embed_dim).permute(0, 3, 1, 2)  # [1, D, 37, 37]
        patch_pos = F.interpolate(patch_pos, scale_factor=scale, mode="bicubic", antialias=False)  # [1, D, gh, gw]
        if patch_pos.shape[-2:] != (grid_h, grid_w):
            raise RuntimeError(f"position-embedding interpolation gave {tuple(patch_pos.shape[-2:])}, expected {(grid_h, grid_w)}")
        patch_pos = patch_pos.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, self.embed_dim)  # [1, gh*gw, D]
        return torch.cat([cls_pos, patch_pos], dim=1).to(self.pos_embed.dtype)  # [1, 1+gh*gw, D]

    def prepare_tokens(self, x: torch.Tensor) -> torch.Tensor:
        """Images ``[B, 3, H, W]`` (H, W multiples of the patch size) -> tokens ``[B, 1 + N, D]``."""
        B, _, H, W = x.shape
        p = self.patch_size
        if H % p or W % p:
            raise ValueError(f"image size {(H, W)} is invalid: expected height and width multiples of {p}")
        tokens = self.patch_embed(x)  # [B, N, D]
        tokens = torch.cat([self.cls_token.expand(B, -1, -1).to(tokens.dtype), tokens], dim=1)  # [B, 1+N, D]
        return tokens + self.interpolate_pos_embed(H // p, W // p)  # [B, 1+N, D]

    def forward_taps(self, x: torch.Tensor, taps: Sequence[int] = (2, 5, 8, 11)) -> list[torch.Tensor]:
        """Final-normed patch tokens after each block in ``taps`` (class token dropped).

        Only blocks ``0 .. max(taps)`` run.

        Args:
            x: images ``[B, 3, H, W]``, ImageNet-normalised.
            taps: block indices, increasing.

        Returns:
            One ``[B, N, D]`` tensor per tap, ``N = (H / 14) * (W / 14)``.
        """
        taps = list(taps)
        if not taps or sorted(taps) != taps or taps[0] < 0 or taps[-1] >= len(self.blocks):
            raise ValueError(f"taps={taps} is invalid: expected increasing block indices in [0, {len(self.blocks) - 1}]")
        h = self.prepare_tokens(x)  # [B, 1+N, D]
        out = []
        for i, block in enumerate(self.blocks[: taps[-1] + 1]):
            h = block(h)  # [B, 1+N, D]
            if i in taps:
                out.append(self.norm(h)[:, 1:])  # [B, N, D]
        return out

    @staticmethod
    def flops_per_block(num_tokens: int, dim: int = 384, mlp_ratio: int = 4) -> float:
        """Multiply-add FLOPs (2 per MAC) of one block on ``num_tokens`` tokens (matmuls only)."""
        n, d = num_tokens, dim
        linear = 2 * n * d * (3 * d + d + 2 * mlp_ratio * d)  # qkv, proj, fc1, fc2
        attention = 2 * 2 * n * n * d  # q @ k^T and attn @ v over all heads
        return float(linear + attention)
