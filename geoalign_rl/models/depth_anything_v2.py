"""Depth Anything V2-Small: DINOv2 ViT-S/14 + DPT head, loadable from the official checkpoint unchanged.

:class:`DepthAnythingV2` has the official module tree (``pretrained.*`` for the ViT, ``depth_head.*``
for the DPT head: 239 tensors, 24,785,089 parameters), so ``depth_anything_v2_vits.pth`` loads
strictly, and computes the same function as the official code for the same weights.

Metric depth: the official release's Small checkpoint is the *relative* model (its head ends in ReLU
and predicts affine-invariant disparity). GeoAlign post-trains for metric depth, so this model, by
default, ends like the official metric variant: ``sigmoid(x) * max_depth`` with ``max_depth = 20`` m
(the paper's depth range 0.001-20 m). The last activation has no parameters, so the same file loads
either way; ``max_depth=None`` gives the relative head (used by the parity tests).

:meth:`DepthAnythingV2.gep_features` is the truncated GEP path: blocks 0-5, the final norm,
``depth_head.projects[1]`` and ``depth_head.resize_layers[1]``; nothing else runs.

Example:
    >>> import torch
    >>> model = load_depth_anything_v2()  # random init
    >>> x = torch.zeros(1, 3, 28, 28)
    >>> model(x).shape, model.gep_features(x).shape
    (torch.Size([1, 28, 28]), torch.Size([1, 96, 4, 4]))
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn as nn

from geoalign_rl.atomic import atomic_torch_save, atomic_write
from geoalign_rl.config import CheckpointMismatchError
from geoalign_rl.models.dinov2 import DINOv2
from geoalign_rl.models.dpt_head import DPTHead
from geoalign_rl.models.weights import state_dict_differences

__all__ = [
    "DepthAnythingV2",
    "load_depth_anything_v2",
    "read_state_dict",
    "check_state_dict",
    "save_state_dict",
    "CheckpointMismatchError",
    "TAPS",
    "GEP_STAGE",
    "GEP_CHANNELS",
    "NUM_PARAMETERS",
]

TAPS = (2, 5, 8, 11)  # blocks whose (final-normed) tokens feed the DPT head (official, ViT-S)
GEP_STAGE = 1  # the paper's geometry_feature_stage: reassembly stage 1 (tap after block 5, 2x upsampling)
GEP_CHANNELS = 96  # out_channels[1]
NUM_PARAMETERS = 24_785_089  # official depth_anything_v2_vits.pth


class DepthAnythingV2(nn.Module):
    """Depth Anything V2-Small.

    Args:
        max_depth: metric output ``sigmoid * max_depth`` in metres; ``None`` for the official
            relative head (ReLU).
    """

    def __init__(self, max_depth: float | None = 20.0):
        super().__init__()
        if max_depth is not None and not max_depth > 0:
            raise ValueError(f"max_depth={max_depth!r} is invalid: expected a positive number of metres or None")
        self.max_depth = max_depth
        self.patch_size = 14
        self.pretrained = DINOv2(embed_dim=384, depth=12, num_heads=6, patch_size=14, train_size=518)
        self.depth_head = DPTHead(384, features=64, out_channels=(48, 96, 192, 384), max_depth=max_depth)

    def _grid(self, images: torch.Tensor) -> tuple[int, int]:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images of shape {tuple(images.shape)} are invalid: expected [B, 3, H, W]")
        H, W = images.shape[-2:]
        if H % 14 or W % 14:
            raise ValueError(f"image size {(H, W)} is invalid: expected height and width multiples of 14")
        return H // 14, W // 14

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """ImageNet-normalised ``[B, 3, H, W]`` -> depth ``[B, H, W]`` (metres unless ``max_depth=None``)."""
        gh, gw = self._grid(images)
        taps = self.pretrained.forward_taps(images, TAPS)  # 4 x [B, gh*gw, 384]
        return self.depth_head(taps, gh, gw)  # [B, H, W]

    def gep_features(self, images: torch.Tensor) -> torch.Tensor:
        """ImageNet-normalised ``[B, 3, H, W]`` -> stage-1 GEP grid ``[B, 96, 2H/14, 2W/14]``.

        Runs blocks 0-5, the final norm, ``projects[1]`` and ``resize_layers[1]`` only.
        """
        gh, gw = self._grid(images)
        (tokens,) = self.pretrained.forward_taps(images, (TAPS[GEP_STAGE],))  # [B, gh*gw, 384]
        return self.depth_head.reassemble_stage(tokens, GEP_STAGE, gh, gw)  # [B, 96, 2gh, 2gw]

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """``encoder`` (ViT and the reassembly layers, the paper's "encoder-side feature extractor")
        and ``depth`` (the fusion and output layers), for the two post-training learning rates."""
        encoder, depth = [], []
        for name, p in self.named_parameters():
            is_encoder = name.startswith("pretrained.") or name.startswith(("depth_head.projects.", "depth_head.resize_layers."))
            (encoder if is_encoder else depth).append(p)
        return {"encoder": encoder, "depth": depth}


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Reads a ``.pth``/``.pt`` (``torch.load(weights_only=True)``, never unpickled) or ``.safetensors`` file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist: expected an official-layout .pth or .safetensors file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path), device="cpu")
    if path.suffix not in (".pth", ".pt", ".bin"):
        raise ValueError(f"checkpoint suffix {path.suffix!r} is invalid: expected .pth, .pt, .bin or .safetensors")
    sd = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointMismatchError(f"{str(path)!r} does not hold a flat state dict of tensors (name -> tensor)")
    return sd


def check_state_dict(model: nn.Module, state_dict: dict[str, torch.Tensor], source: str = "state dict") -> None:
    """Raises :class:`CheckpointMismatchError` naming every missing, unexpected and mis-shaped key."""
    missing, unexpected, wrong = state_dict_differences(model, state_dict)
    misshaped = [f"{k}: got {list(g)}, expected {list(e)}" for k, g, e in wrong]
    if missing or unexpected or misshaped:
        lines = [f"{source} does not have the official Depth Anything V2-Small layout:"]
        for label, items in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped)):
            if items:
                lines.append(f"  {len(items)} {label}: " + ", ".join(items))
        raise CheckpointMismatchError("\n".join(lines))


def save_state_dict(model: DepthAnythingV2, path: str | os.PathLike) -> Path:
    """Writes ``model``'s weights in the official layout (``.pth`` or ``.safetensors``), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if path.suffix == ".safetensors":
        from safetensors.torch import save_file

        atomic_write(path, lambda tmp: save_file(sd, tmp))
    else:
        atomic_torch_save(path, sd)
    return path


def load_depth_anything_v2(path: str | os.PathLike | None = None, max_depth: float | None = 20.0) -> DepthAnythingV2:
    """Depth Anything V2-Small, random-initialised (``path=None``) or strictly loaded from ``path``.

    Args:
        path: an official-layout ``depth_anything_v2_vits.pth`` (or a post-trained file saved by
            :func:`save_state_dict`), ``.pth``/``.pt`` or ``.safetensors``.
        max_depth: see :class:`DepthAnythingV2`.

    Raises:
        CheckpointMismatchError: the file's keys or shapes differ from the official layout (all named).
    """
    model = DepthAnythingV2(max_depth=max_depth)
    if path is not None:
        sd = read_state_dict(path)
        check_state_dict(model, sd, source=f"checkpoint {str(path)!r}")
        model.load_state_dict(sd, strict=True)
    return model
