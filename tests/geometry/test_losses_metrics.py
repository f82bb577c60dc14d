"""SiLog loss and the paper's depth metrics, against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geoalign_rl.geometry.losses import silog_loss, valid_mask
from geoalign_rl.geometry.metrics import METRICS, SILOG_LAMBDA, MetricAccumulator, depth_metrics, format_table


def test_silog_matches_formula_on_valid_pixels():
    torch.manual_seed(0)
    gt = torch.rand(2, 5, 5) * 3 + 0.1
    gt[0, 0, 0] = 0.0  # invalid (below 0.001)
    gt[1, 0, 0] = 25.0  # invalid (beyond 20 m)
    pred = torch.rand(2, 5, 5) * 3 + 0.1
    m = valid_mask(gt)
    d = torch.log(gt[m]) - torch.log(pred[m])
    expected = torch.sqrt((d**2).mean() - 0.5 * d.mean() ** 2)
    torch.testing.assert_close(silog_loss(pred, gt), expected)
    assert silog_loss(pred, gt, lam=1.0) < silog_loss(pred, gt, lam=0.0)


def test_silog_clamps_prediction_and_has_gradient():
    gt = torch.ones(1, 2, 2)
    pred = torch.zeros(1, 2, 2, requires_grad=True)
    loss = silog_loss(pred, gt)
    assert math.isfinite(loss.item())
    (silog_loss(torch.full((1, 2, 2), 0.5, requires_grad=True), gt)).backward()
    with pytest.raises(ValueError, match="no valid ground-truth pixel"):
        silog_loss(torch.ones(1, 2, 2), torch.zeros(1, 2, 2))


def test_metrics_by_hand_and_per_image_averaging():
    gt = torch.tensor([[[1.0, 2.0], [4.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]]])
    pred = torch.tensor([[[2.0, 2.0], [4.0, 9.0]], [[1.0, 1.0], [1.0, 1.0]]])
    m = depth_metrics(pred, gt)
    # image 0 (3 valid pixels): abs_rel = (1 + 0 + 0) / 3; image 1 is perfect; averaged per image
    assert m["abs_rel"] == pytest.approx((1 / 3) / 2)
    assert m["sq_rel"] == pytest.approx((1 / 3) / 2)
    assert m["rmse"] == pytest.approx(math.sqrt(1 / 3) / 2)
    assert m["log10"] == pytest.approx((math.log10(2) / 3) / 2)
    assert m["delta1"] == pytest.approx((2 / 3 + 1) / 2)
    assert m["delta3"] == pytest.approx((2 / 3 + 1) / 2)  # ratio 2 > 1.25^3
    d = torch.tensor([math.log(2), 0.0, 0.0])
    assert m["rmse_log"] == pytest.approx(float(torch.sqrt((d**2).mean())) / 2)


def _dav2_silog(pred: np.ndarray, target: np.ndarray) -> float:
    """Depth Anything V2's metric_depth/util/metric.py eval_depth SiLog, on one image's valid pixels."""
    diff_log = np.log(pred) - np.log(target)
    return float(np.sqrt(np.mean(diff_log**2) - 0.5 * np.mean(diff_log) ** 2))


def test_silog_metric_matches_depth_anything_v2_eval():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.2, 5.0, size=(3, 6, 7))
    pred = gt * rng.uniform(0.5, 2.0, size=(3, 1, 1)) * rng.uniform(0.8, 1.25, size=gt.shape)  # a scale error per image
    gt[0, 0, :3] = 0.0  # invalid pixels are left out
    gt[2, 1, 1] = 30.0
    valid = (gt >= 0.001) & (gt <= 20.0)
    expected = np.mean([_dav2_silog(pred[i][valid[i]], gt[i][valid[i]]) for i in range(3)])
    m = depth_metrics(torch.from_numpy(pred), torch.from_numpy(gt))
    assert m["silog"] == pytest.approx(expected, rel=1e-9)
    assert SILOG_LAMBDA == 0.5
    # a pure global scale error costs sqrt(1 - 0.5) |log s| (lambda = 1 would make it free)
    assert depth_metrics(torch.full((1, 3, 3), 2.0), torch.ones(1, 3, 3))["silog"] == pytest.approx(math.sqrt(0.5) * math.log(2))


def test_accumulator_skips_empty_images_and_table():
    acc = MetricAccumulator()
    acc.update(torch.ones(2, 2, 2), torch.stack([torch.ones(2, 2), torch.zeros(2, 2)]))
    assert acc.images == 1 and acc.skipped == 1 and acc.compute()["abs_rel"] == 0.0
    table = format_table({"a": acc.compute()})
    assert table.splitlines()[0] == "| model | " + " | ".join(METRICS.values()) + " |"
    with pytest.raises(ValueError, match="no image"):
        MetricAccumulator().compute()
