from __future__ import annotations

import colorsys

import pytest
import torch

from geoalign_rl.training.augment import ColorJitter, hsv_to_rgb, rgb_to_hsv


def test_hsv_round_trip_and_matches_colorsys():
    x = torch.rand(6, 3, 5, 5, generator=torch.Generator().manual_seed(0))
    hsv = rgb_to_hsv(x)
    assert torch.allclose(hsv_to_rgb(hsv), x, atol=1e-5)
    for i in range(6):
        ref = colorsys.rgb_to_hsv(*x[i, :, 2, 3].tolist())
        assert torch.allclose(hsv[i, :, 2, 3], torch.tensor(ref), atol=1e-5)


def test_zero_jitter_is_identity_and_jitter_changes_images():
    images = torch.randint(0, 256, (3, 2, 3, 8, 8), dtype=torch.uint8)
    assert torch.equal(ColorJitter(0, 0, 0, 0)(images), images)
    out = ColorJitter()(images, generator=torch.Generator().manual_seed(0))
    assert out.shape == images.shape and not torch.equal(out, images)


def test_same_generator_same_result_and_bad_input():
    images = torch.randint(0, 256, (2, 3, 4, 4), dtype=torch.uint8)
    a = ColorJitter()(images, generator=torch.Generator().manual_seed(3))
    b = ColorJitter()(images, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="hue=0.7"):
        ColorJitter(hue=0.7)
    with pytest.raises(ValueError, match="uint8"):
        ColorJitter()(images.float())
