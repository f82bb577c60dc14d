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
    return torch.stack(_hsv(rgb), dim=-3)


def hsv_to_rgb(hsv: Tensor) -> Tensor:
    """Inverse of :func:`rgb_to_hsv`."""
    return _rgb(*hsv.unbind(-3))


def _hsv(rgb: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Hue, saturation and value ``[..., H, W]`` each of RGB ``[..., 3, H, W]``."""
    r, g, b = rgb.unbind(-3)
    maxc = torch.amax(rgb, -3)
    minc = torch.amin(rgb, -3)
    delta = maxc - minc
    safe = torch.where(delta > 0, delta, 1.0)
    s = torch.where(maxc > 0, delta / torch.where(maxc > 0, maxc, 1.0), 0.0)
    rc, gc, bc = (maxc - r) / safe, (maxc - g) / safe, (maxc - b) / safe
    h = torch.where(maxc == r, bc - gc, torch.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.where(delta > 0, (h / 6.0) % 1.0, 0.0)
    return h, s, maxc


def _rgb(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    """RGB ``[..., 3, H, W]`` of hue, saturation and value ``[..., H, W]``."""
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.to(torch.int64) % 6  # the hue's sector
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    # in sector k red is (v, q, p, p, t, v)[k], green the same at k + 4 and blue at k + 2 (mod 6): one gather
    values = torch.stack((v, q, p, p, t, v), dim=-3)  # [..., 6, H, W]
    return values.gather(-3, torch.stack((i, (i + 4) % 6, (i + 2) % 6), dim=-3))  # [..., 3, H, W]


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

    # Images per pass of _jitter: the float copies of 8 images at 112x112 (1.2 MB) stay in cache (a
    # 32-image batch at once took 1.8x as long on the 2-core EPYC).
    CHUNK = 8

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
        flat = images.reshape(-1, *images.shape[-3:])  # [N, 3, H, W]
        n = flat.shape[0]

        def factor(amount: float) -> Tensor:
            u = torch.rand(n, 1, 1, 1, generator=generator)
            return 1.0 + (2 * u - 1) * amount

        order = torch.randperm(4, generator=generator).tolist()
        draws = {k: factor(a) for k, a in (("b", self.brightness), ("c", self.contrast), ("s", self.saturation))}
        hue_shift = (2 * torch.rand(n, 1, 1, generator=generator) - 1) * self.hue
        ops = [op for op in order if (self.brightness, self.contrast, self.saturation, self.hue)[op] > 0]
        out = torch.empty_like(flat)
        for i in range(0, n, self.CHUNK):
            j = slice(i, i + self.CHUNK)
            out[j] = self._jitter(flat[j], ops, draws["b"][j], draws["c"][j], draws["s"][j], hue_shift[j])
        return out.reshape(*lead, *images.shape[-3:])

    @staticmethod
    def _jitter(images: Tensor, ops: list[int], b: Tensor, c: Tensor, s: Tensor, hue_shift: Tensor) -> Tensor:
        """uint8 ``[n, 3, H, W]`` through the operations ``ops`` (0 brightness, 1 contrast, 2 saturation,
        3 hue) with the per-image factors, to uint8 (every operation is per image)."""
        x = images.float() / 255.0  # [n, 3, H, W]
        for op in ops:
            if op == 0:
                x = x.mul_(b).clamp_(0, 1)
            elif op == 1:
                mean = _grayscale(x).mean(dim=(-3, -2, -1), keepdim=True)  # [n, 1, 1, 1]
                x = x.sub_(mean).mul_(c).add_(mean).clamp_(0, 1)
            elif op == 2:
                gray = _grayscale(x)  # [n, 1, H, W]
                x = x.sub_(gray).mul_(s).add_(gray).clamp_(0, 1)
            else:
                x = _shift_hue(x, hue_shift).clamp_(0, 1)
        return x.mul_(255.0).round_().to(torch.uint8)


def _shift_hue(rgb: Tensor, shift: Tensor) -> Tensor:
    """RGB ``[n, 3, H, W]`` with ``shift [n, 1, 1]`` added to its hue (mod 1)."""
    h, s, v = _hsv(rgb)
    return _rgb((h + shift) % 1.0, s, v)  # [n, 3, H, W]
