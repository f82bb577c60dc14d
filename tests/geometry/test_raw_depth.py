"""Sensor-realism raw depth: holes on glass and thin objects, edge dropout, depth-dependent noise."""

from __future__ import annotations

import numpy as np
import pytest

from geoalign_rl.config import ConfigError
from geoalign_rl.geometry.raw_depth import RawDepthConfig, simulate_raw_depth


def test_failure_modes():
    rng = np.random.default_rng(0)
    gt = np.full((64, 64), 0.5, np.float32)
    gt[:, 32:] = 1.0  # a depth edge at column 32
    glass = np.zeros_like(gt, bool)
    glass[5:15, 5:15] = True
    seg = np.zeros((64, 64), int)
    seg[40:60, 10:12] = 1  # a 2-pixel-wide rod
    seg[40:60, 40:56] = 2  # a wide box
    raw = simulate_raw_depth(gt, transparent=glass, segmentation=seg, rng=rng)
    assert (raw[glass] == 0).all()
    assert (raw[40:60, 10:12] == 0).all()  # thin structure vanishes
    assert (raw[44:56, 44:52] > 0).mean() > 0.9  # wide object survives
    assert (raw[:, 31:33] == 0).mean() > 0.4  # edge dropout
    far = raw[20:30, 45:60][raw[20:30, 45:60] > 0] - 1.0
    near = raw[20:30, 15:28][raw[20:30, 15:28] > 0] - 0.5
    assert far.std() > 2 * near.std() > 0  # noise grows with depth


def test_invalid_ground_truth_stays_invalid_and_config_checks():
    gt = np.zeros((8, 8), np.float32)
    assert (simulate_raw_depth(gt, rng=np.random.default_rng(0)) == 0).all()
    with pytest.raises(ConfigError, match="edge_drop_prob=2"):
        RawDepthConfig(edge_drop_prob=2)
