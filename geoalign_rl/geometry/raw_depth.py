"""Sensor realism: a "raw" depth with the failures of real stereo sensors, next to the ground truth.

The paper's RobbyVLA frames come with raw RealSense D405 depth *and* ground-truth depth; the model
trains on valid ground-truth pixels while the RGB shows what the raw depth misses (transparent and
thin objects). Simulators give perfect depth, so :func:`simulate_raw_depth` degrades it:

* **transparent holes**: pixels of transparent geometry (a mask from the renderer's segmentation)
  are dropped (stereo matching fails on glass);
* **thin structures**: pixels of objects narrower than ``thin_px`` pixels (found by a morphological
  opening of each segment) are dropped;
* **edge dropout**: pixels next to depth discontinuities (relative jump above ``edge_jump``) are
  dropped with probability ``edge_drop_prob`` after a dilation, like stereo occlusion shadows;
* **noise**: Gaussian noise with standard deviation ``noise_at_1m * z**2`` (stereo depth error grows
  with the square of distance), then quantisation to ``quantum_m``;
* **speckle**: a small fraction of random pixels is dropped.

Example:
    >>> import numpy as np
    >>> gt = np.full((32, 32), 0.6, np.float32); gt[:, 16:] = 1.2
    >>> glass = np.zeros((32, 32), bool); glass[4:8, 4:8] = True
    >>> raw = simulate_raw_depth(gt, transparent=glass, rng=np.random.default_rng(0))
    >>> bool((raw[4:8, 4:8] == 0).all()), bool((raw[:, 15:17] == 0).any()), round(float(np.median(raw[:, 20:][raw[:, 20:] > 0])), 2)
    (True, True, 1.2)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoalign_rl.config import PresetConfig, check

__all__ = ["RawDepthConfig", "simulate_raw_depth"]


@dataclass
class RawDepthConfig(PresetConfig):
    """How :func:`simulate_raw_depth` degrades ground-truth depth (defaults: a close-range stereo camera)."""

    # Discontinuities.
    edge_jump: float = 0.05  # relative depth jump between neighbours that counts as an edge
    edge_width_px: int = 2  # dilation of the edge band
    edge_drop_prob: float = 0.7  # probability a pixel in the band is dropped
    # Thin structures narrower than this (pixels) vanish.
    thin_px: int = 3
    # Noise: sigma = noise_at_1m * z^2 metres, then quantised.
    noise_at_1m: float = 0.004
    quantum_m: float = 0.001
    # Random isolated dropouts.
    speckle_prob: float = 0.005

    PRESETS: ClassVar[dict] = {
        # The paper does not simulate sensors (its raw depth is real); "paper" = the defaults, a
        # RealSense-D405-like close-range stereo error model.
        "paper": {},
        "cpu": {},
    }

    def __post_init__(self):
        check(self.edge_jump > 0, "edge_jump", self.edge_jump, "a positive relative jump")
        check(self.edge_width_px >= 0, "edge_width_px", self.edge_width_px, "a non-negative pixel count")
        check(0 <= self.edge_drop_prob <= 1, "edge_drop_prob", self.edge_drop_prob, "a probability in [0, 1]")
        check(self.thin_px >= 0, "thin_px", self.thin_px, "a non-negative pixel count")
        check(self.noise_at_1m >= 0, "noise_at_1m", self.noise_at_1m, "a non-negative standard deviation")
        check(self.quantum_m >= 0, "quantum_m", self.quantum_m, "a non-negative step in metres")
        check(0 <= self.speckle_prob <= 1, "speckle_prob", self.speckle_prob, "a probability in [0, 1]")


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation with a (2r+1)^2 square, by shifted ORs (no scipy)."""
    if r <= 0:
        return mask
    out = np.zeros_like(mask)
    padded = np.pad(mask, r)
    H, W = mask.shape
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out |= padded[dy : dy + H, dx : dx + W]
    return out


def _erode(mask: np.ndarray, r: int) -> np.ndarray:
    return ~_dilate(~mask, r)


def _thin_mask(segmentation: np.ndarray, thin_px: int) -> np.ndarray:
    """Pixels of segments that an opening with a ``thin_px``-wide square removes (thin parts)."""
    r = max(thin_px // 2, 1)
    thin = np.zeros(segmentation.shape, bool)
    for seg_id in np.unique(segmentation):
        if seg_id <= 0:
            continue
        m = segmentation == seg_id
        opened = _dilate(_erode(m, r), r)
        thin |= m & ~opened
    return thin


def simulate_raw_depth(
    depth: np.ndarray,
    transparent: np.ndarray | None = None,
    segmentation: np.ndarray | None = None,
    config: RawDepthConfig | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """A sensor-like raw depth ``[H, W]`` (metres, 0 = no measurement) from ground truth ``depth``.

    Args:
        depth: ground-truth depth ``[H, W]`` in metres (0 = invalid).
        transparent: bool ``[H, W]``, True on transparent geometry (dropped).
        segmentation: int ``[H, W]`` object ids (> 0) for thin-structure dropout; ``None`` skips it.
        config: the error model (defaults: :class:`RawDepthConfig`).
        rng: random generator (default: a fresh unseeded one).
    """
    cfg = config or RawDepthConfig()
    rng = rng or np.random.default_rng()
    d = np.asarray(depth, dtype=np.float32)
    valid = d > 0
    drop = ~valid
    if transparent is not None:
        drop |= np.asarray(transparent, bool)
    if segmentation is not None and cfg.thin_px > 0:
        drop |= _thin_mask(np.asarray(segmentation), cfg.thin_px)
    # Edges: relative jump to the right or lower neighbour.
    edge = np.zeros_like(valid)
    safe = np.where(valid, d, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):  # inf - inf between two invalid pixels
        jump_x = np.abs(np.diff(safe, axis=1)) / np.minimum(safe[:, 1:], safe[:, :-1]) > cfg.edge_jump
        jump_y = np.abs(np.diff(safe, axis=0)) / np.minimum(safe[1:], safe[:-1]) > cfg.edge_jump
    edge[:, 1:] |= jump_x
    edge[:, :-1] |= jump_x
    edge[1:] |= jump_y
    edge[:-1] |= jump_y
    edge = _dilate(edge, cfg.edge_width_px)
    drop |= edge & (rng.random(d.shape) < cfg.edge_drop_prob)
    drop |= rng.random(d.shape) < cfg.speckle_prob
    noisy = d + rng.standard_normal(d.shape).astype(np.float32) * cfg.noise_at_1m * d**2
    if cfg.quantum_m > 0:
        noisy = np.round(noisy / cfg.quantum_m) * cfg.quantum_m
    return np.where(drop | (noisy <= 0), 0.0, noisy).astype(np.float32)
