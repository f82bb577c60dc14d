"""Image preprocessing for the GEP branch, as the paper (Table "Geometry post-training configuration").

``518x518 lower-bound resize with aspect ratio preserved and crop``: the image is scaled so that its
shorter side reaches ``size`` (both sides rounded to multiples of 14, never below ``size``, like the
official ``Resize(keep_aspect_ratio=True, ensure_multiple_of=14, resize_method="lower_bound")``),
center-cropped to ``size x size`` and normalised with the ImageNet mean and std. Resizing is
bicubic (the official code uses OpenCV's ``INTER_CUBIC``; this uses torch's bicubic with antialiasing
when shrinking, so there is no cv2 dependency). Depth maps follow the same geometry with
nearest-neighbour resizing, so valid/invalid pixels are never blended.

Example:
    >>> import torch
    >>> img = torch.randint(0, 256, (2, 3, 480, 640), dtype=torch.uint8)
    >>> preprocess_images(img, 112).shape
    torch.Size([2, 3, 112, 112])
    >>> resized_shape(480, 640, 518)
    (518, 686)
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "resized_shape",
    "preprocess_images",
    "preprocess_depth",
    "normalize_imagenet",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _multiple_of(x: float, multiple: int, min_val: int) -> int:
    y = round(x / multiple) * multiple
    if y < min_val:
        y = math.ceil(x / multiple) * multiple
    return int(y)


def resized_shape(height: int, width: int, size: int, multiple: int = 14) -> tuple[int, int]:
    """``(h, w)`` after the lower-bound, aspect-preserving resize to at least ``size`` (multiples of 14)."""
    if size % multiple:
        raise ValueError(f"size={size} is invalid: expected a multiple of {multiple}")
    scale = max(size / height, size / width)
    return _multiple_of(scale * height, multiple, size), _multiple_of(scale * width, multiple, size)


def _center_crop(x: torch.Tensor, size: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    top, left = (h - size) // 2, (w - size) // 2
    return x[..., top : top + size, left : left + size]


def normalize_imagenet(images: torch.Tensor) -> torch.Tensor:
    """Float RGB in ``[0, 1]`` ``[..., 3, H, W]`` -> ImageNet-normalised."""
    mean = images.new_tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = images.new_tensor(IMAGENET_STD).view(3, 1, 1)
    return (images - mean) / std


def preprocess_images(images: torch.Tensor, size: int = 518) -> torch.Tensor:
    """RGB ``[B, 3, H, W]`` (uint8 or float, 0-255) -> ImageNet-normalised float ``[B, 3, size, size]``."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images of shape {tuple(images.shape)} are invalid: expected [B, 3, H, W] RGB")
    x = images.float()  # [B, 3, H, W] 0-255
    H, W = x.shape[-2:]
    if (H, W) != (size, size):
        h, w = resized_shape(H, W, size)
        if (h, w) != (H, W):
            antialias = h < H or w < W
            x = F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False, antialias=antialias)  # [B, 3, h, w]
            x = x.clamp_(0.0, 255.0)
        x = _center_crop(x, size)  # [B, 3, size, size]
    return normalize_imagenet(x / 255.0)  # [B, 3, size, size]


def preprocess_depth(depth: torch.Tensor, size: int = 518) -> torch.Tensor:
    """Depth ``[B, H, W]`` (metres; 0 or non-finite = invalid) -> ``[B, size, size]``, same geometry as the images."""
    if depth.ndim != 3:
        raise ValueError(f"depth of shape {tuple(depth.shape)} is invalid: expected [B, H, W]")
    H, W = depth.shape[-2:]
    if (H, W) == (size, size):
        return depth
    h, w = resized_shape(H, W, size)
    d = F.interpolate(depth[:, None].float(), size=(h, w), mode="nearest-exact")[:, 0]  # [B, h, w]
    return _center_crop(d, size)  # [B, size, size]
