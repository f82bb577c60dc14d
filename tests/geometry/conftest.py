"""Small synthetic RGB-D datasets for the geometry tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoalign_rl.geometry.dataset import RGBDWriter


def make_dataset(path, episodes: int = 6, frames: int = 4, size: int = 32, seed: int = 0):
    """Frames whose depth is a smooth function of the image (learnable), with a few invalid pixels."""
    rng = np.random.default_rng(seed)
    w = RGBDWriter(path, source="synthetic")
    yy, xx = np.mgrid[0:size, 0:size] / size
    for ep in range(episodes):
        for _ in range(frames):
            a, b = rng.uniform(0.3, 1.0, 2)
            depth = (0.4 + a * yy + 0.5 * b * xx).astype(np.float32)
            depth[rng.random((size, size)) < 0.05] = 0.0
            rgb = np.stack([depth / depth.max(), 1 - xx, yy], -1)
            rgb = (np.clip(rgb, 0, 1) * 255).astype(np.uint8)
            K = np.array([[size, 0, size / 2], [0, size, size / 2], [0, 0, 1]], np.float32)
            w.add(rgb, depth, K, episode=ep, raw_depth=depth * 0)
    return w.close(seed=0)


@pytest.fixture
def tiny_dataset(tmp_path):
    return make_dataset(tmp_path / "ds")


