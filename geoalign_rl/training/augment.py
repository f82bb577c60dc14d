"""Color-jitter augmentation on uint8 image batches, written in torch (no torchvision here).

The paper's policy training uses color jitter with brightness 0.3, contrast 0.4, saturation 0.5 and
hue 0.08 (training configuration table). Each factor is drawn per image, uniformly in
``[1 - b, 1 + b]`` (``[-h, h]`` for hue), and the four operations are applied in a random order per
batch, as torchvision's ``ColorJitter`` does.

Example:
    >>> import torch
    >>> jitter = ColorJitter(0.3, 0.4, 0.5, 0.08)
    >>> images = torch.randint(0, 256, (4, 3, 8, 8), dtype=torch.uint8)
    >>> out = jitter(images, generator=torch.Generator().manual_seed(0))
    >>> out.shape, out.dtype
    (torch.Size([4, 3, 8, 8]), torch.uint8)
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["ColorJitter", "rgb_to_hsv", "hsv_to_rgb"]


def rgb_to_hsv(rgb: Tensor) -> Tensor:
    """RGB in [0, 1], shape ``[..., 3, H, W]`` -> HSV in [0, 1] (hue as a fraction of a turn)."""
    r, g, b = rgb.unbind(-3)
    maxc, _ = rgb.max(-3)
    minc, _ = rgb.min(-3)
    delta = maxc - minc
    safe = torch.where(delta > 0, delta, torch.ones_like(delta))
    s = torch.where(maxc > 0, delta / torch.where(maxc > 0, maxc, torch.ones_like(maxc)), torch.zeros_like(maxc))
    rc, gc, bc = (maxc - r) / safe, (maxc - g) / safe, (maxc - b) / safe
    h = torch.where(maxc == r, bc - gc, torch.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.where(delta > 0, (h / 6.0) % 1.0, torch.zeros_like(h))
    return torch.stack((h, s, maxc), dim=-3)


def hsv_to_rgb(hsv: Tensor) -> Tensor:
    """Inverse of :func:`rgb_to_hsv`."""
    h, s, v = hsv.unbind(-3)
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.to(torch.int64) % 6
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [
        torch.stack(c, dim=-3)
        for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))
    ]
    out = torch.zeros_like(hsv)
    for k, c in enumerate(choices):
        out = torch.where((i == k).unsqueeze(-3), c, out)
    return out


def _grayscale(x: Tensor) -> Tensor:
    r, g, b = x.unbind(-3)
    return (0.299 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


class ColorJitter:
    """Random brightness, contrast, saturation and hue, per image.

    Args:
        brightness: maximum relative brightness change (0 disables).
        contrast: maximum relative contrast change.
        saturation: maximum relative saturation change.
        hue: maximum hue shift, as a fraction of a turn (at most 0.5).
    """

    def __init__(self, brightness: float = 0.3, contrast: float = 0.4, saturation: float = 0.5, hue: float = 0.08):
        for name, value, top in (("brightness", brightness, None), ("contrast", contrast, None),
                                 ("saturation", saturation, None), ("hue", hue, 0.5)):
            if value < 0 or (top is not None and value > top):
                raise ValueError(f"ColorJitter {name}={value!r} is invalid: expected 0 <= {name}" + (f" <= {top}" if top else ""))
        self.brightness, self.contrast, self.saturation, self.hue = brightness, contrast, saturation, hue

    def __call__(self, images: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Jitters uint8 ``[N, 3, H, W]`` (or ``[N, V, 3, H, W]``, one draw per image) and returns uint8."""
        if images.dtype != torch.uint8 or images.shape[-3] != 3:
            raise ValueError(f"expected uint8 images [..., 3, H, W], got {images.dtype} {tuple(images.shape)}")
        lead = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:]).float() / 255.0  # [N, 3, H, W]
        n = x.shape[0]

        def factor(amount: float) -> Tensor:
            u = torch.rand(n, 1, 1, 1, generator=generator)
            return 1.0 + (2 * u - 1) * amount

        order = torch.randperm(4, generator=generator).tolist()
        draws = {k: factor(a) for k, a in (("b", self.brightness), ("c", self.contrast), ("s", self.saturation))}
        hue_shift = (2 * torch.rand(n, 1, 1, generator=generator) - 1) * self.hue
        for op in order:
            if op == 0 and self.brightness > 0:
                x = (x * draws["b"]).clamp(0, 1)
            elif op == 1 and self.contrast > 0:
                mean = _grayscale(x).mean(dim=(-3, -2, -1), keepdim=True)
                x = ((x - mean) * draws["c"] + mean).clamp(0, 1)
            elif op == 2 and self.saturation > 0:
                gray = _grayscale(x)
                x = ((x - gray) * draws["s"] + gray).clamp(0, 1)
            elif op == 3 and self.hue > 0:
                hsv = rgb_to_hsv(x)
                h = (hsv[:, 0] + hue_shift) % 1.0
                x = hsv_to_rgb(torch.stack((h, hsv[:, 1], hsv[:, 2]), dim=1)).clamp(0, 1)
        return (x * 255.0).round().to(torch.uint8).reshape(*lead, *images.shape[-3:])
