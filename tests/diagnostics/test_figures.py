"""Diagnostic figures: each PNG is written, non-trivial, and bad input is named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoalign_rl.diagnostics.figures import attention_panel, depth_panel, success_chart, training_curves


def assert_nontrivial_png(path: Path, min_size=(300, 200)) -> np.ndarray:
    import matplotlib.image

    assert path.exists() and path.stat().st_size > 5_000
    img = matplotlib.image.imread(path)
    assert img.shape[1] >= min_size[0] and img.shape[0] >= min_size[1]
    assert img[..., :3].std() > 0.05  # not a blank canvas
    assert not list(path.parent.glob(f".{path.stem}.tmp*"))
    return img


def test_depth_panel_shares_the_color_scale_and_blanks_the_far_plane(tmp_path):
    rgb = torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8)
    measured = torch.rand(2, 28, 28) + 0.5
    measured[:, :5] = 100.0  # far plane: beyond max_depth
    path = depth_panel(rgb, measured, measured.clamp(max=1.5) * 1.1, tmp_path / "depth.png", size=28, max_depth=20.0,
                       camera_names=["a", "b"])
    assert_nontrivial_png(path)
    path = depth_panel(rgb, None, measured, tmp_path / "no_measured.png", size=28)  # a sim without depth
    assert_nontrivial_png(path)
    with pytest.raises(ValueError, match=r"predicted depth of shape \(2, 14, 14\)"):
        depth_panel(rgb, measured, torch.zeros(2, 14, 14), tmp_path / "x.png", size=28)


def test_attention_panel_is_views_by_queries(tmp_path):
    rgb = torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8)
    attn = torch.rand(2, 4, 2, 4, 4)
    wide = assert_nontrivial_png(attention_panel(rgb, attn, tmp_path / "a.png", size=28))
    narrow = assert_nontrivial_png(attention_panel(rgb, attn[:, :2], tmp_path / "b.png", size=28, head=1))
    assert wide.shape[1] > 1.5 * narrow.shape[1]  # one column per query
    with pytest.raises(ValueError, match="head=2"):
        attention_panel(rgb, attn, tmp_path / "c.png", size=28, head=2)
    with pytest.raises(ValueError, match=r"attention of shape \(2, 4, 3, 4, 4\)"):
        attention_panel(rgb, torch.rand(2, 4, 3, 4, 4), tmp_path / "c.png", size=28)


def _write_eval(folder: Path, variant: str, rate: float) -> None:
    folder.mkdir(parents=True)
    with open(folder / "episodes.jsonl", "w") as f:
        for task in ("aloha/plate_top", "aloha/transparent_bottle"):
            for s in range(10):
                f.write(json.dumps({"task": task, "seed": s, "success": s < 10 * rate, "steps": 5,
                                    "episode_return": 0.0, "wall_time": 0.1, "variant": variant}) + "\n")


def test_success_chart_and_training_curves(tmp_path):
    _write_eval(tmp_path / "e1", "geoalign", 0.7)
    _write_eval(tmp_path / "e2", "rgb_only", 0.3)
    assert_nontrivial_png(success_chart([tmp_path / "e1", tmp_path / "e2"], tmp_path / "s.png"))
    with pytest.raises(FileNotFoundError, match="no episodes"):
        success_chart([tmp_path / "nothing"], tmp_path / "s2.png")
    for run, scale in (("r1", 1.0), ("r2", 2.0)):
        (tmp_path / run / "scalars").mkdir(parents=True)
        rows = ["step,value"] + [f"{10 * i},{scale / (i + 1)}" for i in range(20)] + ["190,0.01"]  # resumed step
        (tmp_path / run / "scalars" / "loss.csv").write_text("\n".join(rows) + "\n")
    assert_nontrivial_png(training_curves([tmp_path / "r1", tmp_path / "r2"], tmp_path / "c.png"))
    with pytest.raises(FileNotFoundError, match="lr.csv"):
        training_curves([tmp_path / "r1"], tmp_path / "c2.png", scalars=["lr"])


def test_figures_cli(tmp_path, aloha_actor):
    from geoalign_rl.cli import main
    from geoalign_rl.policy.checkpoint import save_policy

    save_policy(aloha_actor(), tmp_path / "policy")
    for figure in ("depth", "attention"):
        out = tmp_path / f"{figure}.png"
        assert main(["figures", figure, "--ckpt", str(tmp_path / "policy"), "--task", "aloha/plate_top",
                     "--steps", "3", "--out", str(out)]) == 0
        assert_nontrivial_png(out)
    _write_eval(tmp_path / "eval", "geoalign", 0.5)
    assert main(["figures", "success", str(tmp_path / "eval"), "--out", str(tmp_path / "s.png")]) == 0
    assert_nontrivial_png(tmp_path / "s.png")
    (tmp_path / "run" / "scalars").mkdir(parents=True)
    (tmp_path / "run" / "scalars" / "loss.csv").write_text("".join(f"{i},{1 / (i + 1)}\n" for i in range(10)))
    assert main(["figures", "curves", str(tmp_path / "run"), "--out", str(tmp_path / "c.png")]) == 0
    assert_nontrivial_png(tmp_path / "c.png")
