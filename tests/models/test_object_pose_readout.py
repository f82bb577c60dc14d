"""ObjectPoseReadout: shapes, the fitted normalization, and that it learns where a thing is in the image."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.models.object_pose_readout import ObjectPoseReadout
from geoalign_rl.models.semantic_encoder import SemanticConfig, build_semantic_encoder
from tests.conftest import bright_square_batch


def test_fit_sets_the_statistics_and_round_trips():
    readout = ObjectPoseReadout(d_v=16, pose_dim=3, num_heads=2)
    poses = torch.tensor([[0.1, 0.5, 2.0], [0.3, 0.5, 4.0]])
    readout.fit(poses)
    assert torch.allclose(readout.mean, torch.tensor([0.2, 0.5, 3.0]))
    assert torch.allclose(readout.std, torch.tensor([0.1, 1e-3, 1.0]))  # a constant entry keeps eps
    assert torch.allclose(readout.normalize(poses)[:, 0], torch.tensor([-1.0, 1.0]))
    assert torch.allclose(readout.denormalize(readout.normalize(poses)), poses)
    assert set(readout.state_dict()) >= {"mean", "std"}  # a saved policy carries them
    with pytest.raises(ValueError, match="non-finite"):
        readout.fit(torch.tensor([[float("nan"), 0.0, 0.0]]))
    with pytest.raises(ValueError, match="pose_dim=0"):
        ObjectPoseReadout(d_v=16, pose_dim=0)


def test_masked_tokens_do_not_change_the_prediction():
    readout = ObjectPoseReadout(d_v=16, pose_dim=2, num_heads=2)
    tokens = torch.randn(2, 6, 16)
    mask = torch.tensor([[True] * 4 + [False] * 2] * 2)
    changed = tokens.clone()
    changed[:, 4:] = 100.0
    assert torch.allclose(readout(tokens, mask), readout(changed, mask), atol=1e-6)


def test_it_learns_the_position_of_a_bright_square():
    """Trained with a compact encoder on images of one bright square, the readout finds the square far
    better than predicting the mean: the regression this readout adds to training can be learned."""
    torch.manual_seed(0)
    cfg = SemanticConfig(image_size=32, patch_size=8, stem="conv", width_layers=1, num_heads=2,
                         num_instruction_tokens=1, instruction_dim=8)
    encoder = build_semantic_encoder(cfg, num_views=1, d_v=32)
    readout = ObjectPoseReadout(d_v=32, pose_dim=2, num_heads=2)

    def batch(n, g):
        return bright_square_batch(n, g, low=2, high=28)

    g = torch.Generator().manual_seed(0)
    readout.fit(batch(512, g)[1])
    opt = torch.optim.Adam([*encoder.parameters(), *readout.parameters()], lr=1e-3)
    text = torch.zeros(64, 8)
    for _ in range(300):  # the loss plateaus for ~150 steps (uniform attention), then falls by 100x
        images, xy = batch(64, g)
        tokens, mask = encoder(images, text)
        loss = ((readout(tokens, mask) - readout.normalize(xy)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    images, xy = batch(256, torch.Generator().manual_seed(1))
    with torch.no_grad():
        pred = readout.denormalize(readout(*encoder(images, torch.zeros(256, 8))))
    error = (pred - xy).norm(dim=-1).mean()
    baseline = (xy.mean(0) - xy).norm(dim=-1).mean()
    assert error < 0.2 * baseline, (float(error), float(baseline))
