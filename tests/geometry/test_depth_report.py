"""The depth table per split and pixel class: each class is measured on its own pixels only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoalign_rl.geometry.dataset import PIXEL_CLASSES, RGBDWriter
from geoalign_rl.geometry.depth_report import CONSTANT_ROW, depth_report, report_markdown
from geoalign_rl.geometry.train import evaluate

OPAQUE, TRANSPARENT = PIXEL_CLASSES.index("opaque"), PIXEL_CLASSES.index("transparent")


class Ones(torch.nn.Module):
    """Predicts 1 m everywhere."""

    def __init__(self):
        super().__init__()
        self.unused = torch.nn.Parameter(torch.zeros(1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return torch.ones(images.shape[0], *images.shape[2:])  # [B, S, S]


@pytest.fixture
def two_class_dataset(tmp_path):
    """Opaque left half at 1 m, transparent right half at 2 m; episode 4 held out."""
    w = RGBDWriter(tmp_path / "ds", source="t")
    classes = np.full((28, 28), OPAQUE, np.uint8)
    classes[:, 14:] = TRANSPARENT
    depth = np.where(classes == OPAQUE, 1.0, 2.0).astype(np.float32)
    for ep in range(5):
        for _ in range(2):
            w.add(np.zeros((28, 28, 3), np.uint8), depth, np.eye(3), ep, classes=classes)
    return w.close(seed=0, held_out=[4])


def test_each_class_on_its_own_pixels(two_class_dataset):
    m = evaluate(Ones(), two_class_dataset, "test", image_size=28, by_class=True)
    assert m["abs_rel"] == pytest.approx(0.25)  # half the pixels exact, half off by 1/2
    assert set(m["by_class"]) == {"opaque", "transparent"}  # no scene pixels: no scene row
    assert m["by_class"]["opaque"]["abs_rel"] == 0.0 and m["by_class"]["opaque"]["delta1"] == 1.0
    assert m["by_class"]["transparent"]["abs_rel"] == pytest.approx(0.5)
    assert m["by_class"]["transparent"]["images"] == m["images"] == two_class_dataset.frames("test").size


def test_report_covers_both_test_splits_and_the_constant(two_class_dataset):
    report = depth_report(two_class_dataset, {"ones": Ones()}, image_size=28)
    assert list(report["splits"]) == ["test", "test_objects"] and report["skipped"] == []
    held = report["splits"]["test_objects"]
    assert held["images"] == 2 and list(held["rows"]) == ["ones", CONSTANT_ROW]
    assert list(held["classes"]) == ["opaque", "transparent"] and "by_class" not in held["rows"]["ones"]
    text = report_markdown(report)
    assert "## test_objects split of" in text and "### test_objects: transparent pixels (2 images with some)" in text
