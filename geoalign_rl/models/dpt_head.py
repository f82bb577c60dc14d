"""The DPT depth head of Depth Anything V2-Small (``depth_head.*`` in the official checkpoint).

Four ViT taps are *reassembled* into a feature pyramid (``projects[i]``: 1x1 conv to
``out_channels[i]``; ``resize_layers[i]``: 4x and 2x transposed convs, identity, a stride-2 conv), then
fused coarse to fine by RefineNet-style blocks and decoded to one depth channel at the input
resolution. Stage 1 of the reassembly (``projects[1]`` then ``resize_layers[1]``) is what GeoAlign
keeps as its GEP feature (:meth:`DPTHead.reassemble_stage`).

The last activation decides what the head predicts: ``ReLU`` for the official relative (disparity)
model, ``Sigmoid`` times ``max_depth`` for the metric variant (``metric_depth/`` in the official repo).

Example:
    >>> import torch
    >>> head = DPTHead(max_depth=20.0)
    >>> taps = [torch.zeros(1, 4, 384) for _ in range(4)]
    >>> head(taps, 2, 2).shape
    torch.Size([1, 28, 28])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["DPTHead", "FeatureFusionBlock", "ResidualConvUnit"]


class ResidualConvUnit(nn.Module):
    """``x + conv2(relu(conv1(relu(x))))`` with 3x3 convs."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, kernel_size=3, padding=1)
        self.conv2 = nn.Conv2d(features, features, kernel_size=3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv1(F.relu(x))  # [B, F, h, w]
        out = self.conv2(F.relu(out))  # [B, F, h, w]
        return out + x  # [B, F, h, w]


class FeatureFusionBlock(nn.Module):
    """Adds a skip (through ``resConfUnit1``), refines, upsamples (bilinear, aligned corners), 1x1 conv."""

    def __init__(self, features: int):
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, kernel_size=1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None, size: Sequence[int] | None = None) -> torch.Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)  # [B, F, h, w]
        x = self.resConfUnit2(x)  # [B, F, h, w]
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)  # [B, F, 2h, 2w]
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)  # [B, F, *size]
        return self.out_conv(x)  # [B, F, ...]


class DPTHead(nn.Module):
    """DPT head for ViT-S: ``features=64``, ``out_channels=(48, 96, 192, 384)``, no class-token readout.

    Args:
        in_channels: ViT token width.
        features: width of the fusion path.
        out_channels: reassembly widths of the four taps.
        max_depth: metres for the metric output ``sigmoid * max_depth``; ``None`` gives the official
            relative head (ReLU), which the parity tests compare against.
    """

    def __init__(
        self,
        in_channels: int = 384,
        features: int = 64,
        out_channels: Sequence[int] = (48, 96, 192, 384),
        max_depth: float | None = 20.0,
    ):
        super().__init__()
        self.max_depth = max_depth
        self.projects = nn.ModuleList(nn.Conv2d(in_channels, c, kernel_size=1) for c in out_channels)
        self.resize_layers = nn.ModuleList(
            [
                nn.ConvTranspose2d(out_channels[0], out_channels[0], kernel_size=4, stride=4),
                nn.ConvTranspose2d(out_channels[1], out_channels[1], kernel_size=2, stride=2),
                nn.Identity(),
                nn.Conv2d(out_channels[3], out_channels[3], kernel_size=3, stride=2, padding=1),
            ]
        )
        scratch = nn.Module()
        for i, c in enumerate(out_channels, start=1):
            setattr(scratch, f"layer{i}_rn", nn.Conv2d(c, features, kernel_size=3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(scratch, f"refinenet{i}", FeatureFusionBlock(features))
        scratch.output_conv1 = nn.Conv2d(features, features // 2, kernel_size=3, padding=1)
        scratch.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, 32, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 1, kernel_size=1),
            nn.ReLU() if max_depth is None else nn.Sigmoid(),
        )
        self.scratch = scratch

    def reassemble_stage(self, tokens: torch.Tensor, stage: int, grid_h: int, grid_w: int) -> torch.Tensor:
        """Tokens ``[B, N, C]`` of tap ``stage`` -> reassembled map (stage 1: ``[B, 96, 2 gh, 2 gw]``)."""
        x = tokens.transpose(1, 2).reshape(tokens.shape[0], tokens.shape[-1], grid_h, grid_w)  # [B, C, gh, gw]
        x = self.projects[stage](x)  # [B, c_i, gh, gw]
        return self.resize_layers[stage](x)  # [B, c_i, s_i*gh, s_i*gw]

    def forward(self, taps: Sequence[torch.Tensor], grid_h: int, grid_w: int) -> torch.Tensor:
        """Four tap token tensors ``[B, N, C]`` -> depth ``[B, 14 gh, 14 gw]``."""
        l1, l2, l3, l4 = (self.reassemble_stage(t, i, grid_h, grid_w) for i, t in enumerate(taps))
        s = self.scratch
        l1, l2, l3, l4 = s.layer1_rn(l1), s.layer2_rn(l2), s.layer3_rn(l3), s.layer4_rn(l4)  # [B, 64, 4g|2g|g|g/2]
        path = s.refinenet4(l4, size=l3.shape[2:])  # [B, 64, g, g]
        path = s.refinenet3(path, l3, size=l2.shape[2:])  # [B, 64, 2g, 2g]
        path = s.refinenet2(path, l2, size=l1.shape[2:])  # [B, 64, 4g, 4g]
        path = s.refinenet1(path, l1)  # [B, 64, 8g, 8g]
        out = s.output_conv1(path)  # [B, 32, 8g, 8g]
        out = F.interpolate(out, size=(grid_h * 14, grid_w * 14), mode="bilinear", align_corners=True)  # [B, 32, H, W]
        out = s.output_conv2(out)  # [B, 1, H, W] in (0, 1) (metric) or [0, inf) (relative)
        if self.max_depth is not None:
            out = out * self.max_depth  # [B, 1, H, W] metres
        return out.squeeze(1)  # [B, H, W]
