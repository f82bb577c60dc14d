"""The GEP encoder: multi-view RGB -> the geometry feature grid ``Phi`` the aligner queries.

Paper, Method "Geometry-Enhanced Post-Trained Feature Extraction" and Implementation Details "GEP
feature branch details": each view is resized to 518x518 (lower-bound resize, crop, ImageNet
normalisation), passed through the post-trained Depth Anything V2-Small up to reassembly stage 1
(``geometry_feature_stage=1``: blocks 0-5, ``projects[1]``, 2x ``resize_layers[1]``) giving a 74x74x96
grid per view; a linear projection maps each cell to ``d_g = 256``, 2D sine-cosine position embeddings
and a learned view embedding are added, and the views are flattened into
``Phi [B, V * 74 * 74, 256]`` (5,476 tokens per view).

The backbone is frozen by default (``frozen=False`` for the paper's "w/ unfrozen encoder" ablation);
the "w/o post-training" ablation points ``checkpoint`` at the weights before post-training.
:meth:`GEPEncoder.features` and :meth:`GEPEncoder.embed` are separate so that policy training can
read cached features (``geoalign geometry cache``) and only run :meth:`embed`.

Example:
    >>> import torch
    >>> enc = GEPEncoder(GEPConfig.from_preset("cpu", image_size=28))
    >>> images = torch.randint(0, 256, (1, 2, 3, 32, 40), dtype=torch.uint8)  # [B, V, 3, H, W]
    >>> feats = enc.features(images)
    >>> feats.shape, enc.grid_size
    (torch.Size([1, 2, 96, 4, 4]), (4, 4))
    >>> enc.embed(feats).shape  # [B, V*h*w, d_g]
    torch.Size([1, 32, 256])
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn as nn

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.models.depth_anything_v2 import GEP_CHANNELS, DepthAnythingV2, load_depth_anything_v2
from geoalign_rl.models.precision import PRECISIONS, autocast_context
from geoalign_rl.models.preprocess import preprocess_images

__all__ = ["GEPConfig", "GEPEncoder", "sincos_pos_embed_2d"]


@dataclass
class GEPConfig(PresetConfig):
    """Configuration of the GEP branch."""

    # Input: square side after preprocessing (multiple of 14) and number of camera views.
    image_size: int = 518
    num_views: int = 3
    # Geometry tokens: width of Phi after the linear projection.
    d_g: int = 256
    # Backbone weights: an official-layout DA-V2-Small file (post-trained, or the original for the
    # "w/o post-training" ablation); None = random init (tests, smoke runs).
    checkpoint: str | None = None
    max_depth: float = 20.0  # metric head range in metres (only matters for depth, not features)
    frozen: bool = True  # False = the "w/ unfrozen encoder" ablation
    # Numerics: "float32", "bfloat16" (autocast) or "auto" (bf16 on CUDA or AMX CPUs only).
    precision: str = "auto"

    PRESETS: ClassVar[dict] = {
        # Paper, Implementation Details "GEP feature branch details" (518x518, 74x74 grid, d_g=256)
        # and Table "Training and deployment configuration" (3 views: cam_high and the two wrists).
        "paper": {"image_size": 518, "num_views": 3, "d_g": 256},
        # CPU: 112x112 inputs (16x16 grid, 256 tokens per view), 2 views.
        "cpu": {"image_size": 112, "num_views": 2, "d_g": 256},
    }

    def __post_init__(self):
        check(self.image_size > 0 and self.image_size % 14 == 0, "image_size", self.image_size, "a positive multiple of 14")
        check(self.num_views >= 1, "num_views", self.num_views, "at least 1")
        check(self.d_g > 0 and self.d_g % 4 == 0, "d_g", self.d_g, "a positive multiple of 4 (2D sine-cosine embedding)")
        check(self.max_depth > 0, "max_depth", self.max_depth, "a positive number of metres")
        check(self.precision in PRECISIONS, "precision", self.precision, f"one of {PRECISIONS}")


def sincos_pos_embed_2d(dim: int, grid_h: int, grid_w: int) -> torch.Tensor:
    """MAE-style fixed 2D sine-cosine embedding ``[grid_h * grid_w, dim]`` (rows first, then columns)."""
    if dim % 4:
        raise ValueError(f"dim={dim} is invalid: expected a multiple of 4")
    omega = 1.0 / 10000 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim / 4))  # [dim/4]
    ys, xs = torch.meshgrid(torch.arange(grid_h, dtype=torch.float64), torch.arange(grid_w, dtype=torch.float64), indexing="ij")

    def encode(pos: torch.Tensor) -> torch.Tensor:
        angles = pos.reshape(-1, 1) * omega  # [h*w, dim/4]
        return torch.cat([angles.sin(), angles.cos()], dim=1)  # [h*w, dim/2]

    return torch.cat([encode(ys), encode(xs)], dim=1).float()  # [h*w, dim]


class GEPEncoder(nn.Module):
    """Multi-view RGB -> GEP features ``[B, V, 96, h, w]`` -> ``Phi [B, V*h*w, d_g]``."""

    def __init__(self, config: GEPConfig):
        super().__init__()
        self.config = config
        self.backbone: DepthAnythingV2 = load_depth_anything_v2(config.checkpoint, max_depth=config.max_depth)
        side = 2 * (config.image_size // 14)
        self.grid_size: tuple[int, int] = (side, side)
        self.proj = nn.Linear(GEP_CHANNELS, config.d_g)
        self.view_embed = nn.Parameter(torch.zeros(config.num_views, config.d_g))
        self.register_buffer("pos_embed", sincos_pos_embed_2d(config.d_g, side, side), persistent=False)
        self.set_frozen(config.frozen)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier projection, zero bias, small normal view embeddings."""
        nn.init.xavier_uniform_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)
        nn.init.normal_(self.view_embed, std=0.02)

    def set_frozen(self, frozen: bool) -> None:
        """Freezes (no grad, eval mode) or unfreezes the DA-V2 backbone."""
        self.frozen = frozen
        self.backbone.requires_grad_(not frozen)
        self.backbone.train(self.training and not frozen)

    def train(self, mode: bool = True) -> GEPEncoder:
        super().train(mode)
        self.backbone.train(mode and not self.frozen)
        return self

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """``backbone`` (empty when frozen; the unfrozen ablation trains it at a lower LR) and ``embed``."""
        backbone = [p for p in self.backbone.parameters() if p.requires_grad]
        return {"backbone": backbone, "embed": [self.proj.weight, self.proj.bias, self.view_embed]}

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """RGB ``[B, V, 3, H, W]`` (uint8 or float 0-255, any H, W) -> GEP grid ``[B, V, 96, h, w]`` float32.

        Runs under ``no_grad`` when frozen; bfloat16 autocast per ``config.precision``.
        """
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"images of shape {tuple(images.shape)} are invalid: expected [B, V, 3, H, W] RGB")
        B, V = images.shape[:2]
        if V != self.config.num_views:
            raise ValueError(f"got {V} views: expected num_views={self.config.num_views}")
        device = self.proj.weight.device
        grad = contextlib.nullcontext() if not self.frozen else torch.no_grad()
        with grad:
            x = preprocess_images(images.to(device).flatten(0, 1), self.config.image_size)  # [B*V, 3, S, S]
            with autocast_context(self.config.precision, device):
                f = self.backbone.gep_features(x)  # [B*V, 96, h, w]
        return f.float().unflatten(0, (B, V))  # [B, V, 96, h, w]

    def embed(self, features: torch.Tensor) -> torch.Tensor:
        """GEP grid ``[B, V, 96, h, w]`` -> ``Phi [B, V*h*w, d_g]`` (projection + 2D sin-cos + view embedding)."""
        B, V, C, h, w = features.shape
        if (C, h, w) != (GEP_CHANNELS, *self.grid_size) or V != self.config.num_views:
            raise ValueError(
                f"features of shape {tuple(features.shape)} are invalid: expected "
                f"[B, {self.config.num_views}, {GEP_CHANNELS}, {self.grid_size[0]}, {self.grid_size[1]}]"
            )
        x = features.to(self.proj.weight.dtype).flatten(3).transpose(2, 3)  # [B, V, h*w, 96]
        # the projection's bias, the position and the view embeddings summed once, then added in one pass
        offset = self.proj.bias + self.pos_embed + self.view_embed[:, None, :]  # [V, h*w, d_g]
        x = nn.functional.linear(x, self.proj.weight) + offset  # [B, V, h*w, d_g]
        return x.flatten(1, 2)  # [B, V*h*w, d_g]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """RGB ``[B, V, 3, H, W]`` -> ``Phi [B, V*h*w, d_g]``."""
        return self.embed(self.features(images))  # [B, V*h*w, d_g]
