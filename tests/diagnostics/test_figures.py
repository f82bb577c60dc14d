"""Diagnostic figures: each PNG is written, non-trivial, and bad input is named; and the drawn figure
shows what it must (bar heights = success rates, heat maps = attention weights, one depth scale per row,
curves = the logged scalars), read off the matplotlib Figure captured as it is saved."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from geoalign_rl.diagnostics import figures
from geoalign_rl.diagnostics.figures import attention_panel, depth_panel, success_chart, training_curves
from geoalign_rl.diagnostics.recording import attention_overlay, gep_view
from geoalign_rl.models.preprocess import preprocess_depth


@pytest.fixture
def saved_figures(monkeypatch):
    """The matplotlib Figures saved during the test, in order (captured in ``Figure.savefig``)."""
    from matplotlib.figure import Figure

    saved, savefig = [], Figure.savefig

    def capture(fig, *args, **kwargs):
        saved.append(fig)
        return savefig(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", capture)
    return saved


def assert_nontrivial_png(path: Path, min_size=(300, 200)) -> np.ndarray:
    import matplotlib.image

    assert path.exists() and path.stat().st_size > 5_000
    img = matplotlib.image.imread(path)
    assert img.shape[1] >= min_size[0] and img.shape[0] >= min_size[1]
    assert img[..., :3].std() > 0.05  # not a blank canvas
    assert not list(path.parent.glob(".*tmp*"))  # the temporary file was moved into place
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


def _write_rates(folder: Path, variant: str, rates: dict[str, float]) -> None:
    """10 episodes per task, the first ``10 * rate`` of them successes."""
    folder.mkdir(parents=True)
    with open(folder / "episodes.jsonl", "w") as f:
        for task, rate in rates.items():
            for s in range(10):
                f.write(json.dumps({"task": task, "seed": s, "success": s < round(10 * rate), "steps": 5,
                                    "episode_return": 0.0, "wall_time": 0.1, "variant": variant}) + "\n")


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval, written out here."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def test_success_chart_bars_are_the_success_rates_with_wilson_bars(tmp_path, saved_figures):
    from matplotlib.colors import to_rgba
    from matplotlib.container import BarContainer

    _write_rates(tmp_path / "e1", "geoalign", {"aloha/plate_top": 0.7, "aloha/transparent_bottle": 0.4})
    _write_rates(tmp_path / "e2", "rgb_only", {"aloha/plate_top": 0.3, "aloha/transparent_bottle": 0.1})
    success_chart([tmp_path / "e1", tmp_path / "e2"], tmp_path / "s.png")
    (fig,) = saved_figures
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.get_xticklabels()] == ["plate_top", "transparent_bottle", "Average"]
    bars = {c.get_label(): c for c in ax.containers if isinstance(c, BarContainer)}
    assert list(bars) == ["geoalign", "rgb_only"]
    # successes per task (of 10) and pooled over both tasks (of 20), the paper's "Average"
    expected = {"geoalign": [(7, 10), (4, 10), (11, 20)], "rgb_only": [(3, 10), (1, 10), (4, 20)]}
    for variant, cells in expected.items():
        rects = list(bars[variant])
        assert [r.get_height() for r in rects] == pytest.approx([100 * k / n for k, n in cells])
        segments = bars[variant].errorbar.lines[2][0].get_segments()  # one vertical bar per rect
        for rect, seg, (k, n) in zip(rects, segments, cells):
            lo, hi = _wilson(k, n)
            assert seg[:, 0] == pytest.approx([rect.get_x() + rect.get_width() / 2] * 2)
            assert sorted(seg[:, 1]) == pytest.approx([100 * lo, 100 * hi], abs=1e-6)
    # bars of a task sit side by side, in the task's column; geoalign is the red one
    assert [r.get_x() < 0 < r.get_x() + 2 * r.get_width() for r in bars["geoalign"]] == [True, False, False]
    assert bars["geoalign"][0].get_facecolor() == to_rgba("tab:red")
    assert bars["rgb_only"][0].get_facecolor() != to_rgba("tab:red")


def test_attention_panel_draws_each_querys_weights_over_each_view(tmp_path, saved_figures, monkeypatch):
    drawn = []

    def spy(rgb, attention, *args, **kwargs):
        drawn.append(np.array(attention))
        return attention_overlay(rgb, attention, *args, **kwargs)

    monkeypatch.setattr(figures, "attention_overlay", spy)
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (2, 3, 30, 40), dtype=torch.uint8, generator=g)
    # softmax over all views and cells per head and query, as the aligner's attention
    attn = torch.randn(3, 4, 2 * 4 * 4, generator=g).softmax(-1).reshape(3, 4, 2, 4, 4)  # [heads, K, V, h, w]
    for head in (None, 2):
        drawn.clear()
        attention_panel(rgb, attn, tmp_path / f"a{head}.png", size=28, head=head, camera_names=["high", "wrist"])
        fig = saved_figures[-1]
        want = attn.mean(0) if head is None else attn[head]  # [K, V, h, w]
        grid = np.array(drawn).reshape(2, 4, 4, 4)  # drawn row by row: [V, K, h, w]
        np.testing.assert_allclose(grid, want.transpose(0, 1).numpy(), rtol=0, atol=1e-6)
        # each query's heat maps over the two views hold all its weight (the mean over heads of sums of 1)
        np.testing.assert_allclose(grid.sum(axis=(0, 2, 3)), np.ones(4), atol=1e-5)
        axes = np.array(fig.axes).reshape(2, 4)
        view = gep_view(rgb, 28).numpy()
        for v in range(2):
            for k in range(4):
                shown = axes[v, k].images[0].get_array()
                np.testing.assert_array_equal(shown, attention_overlay(view[v], want[k, v].numpy()))
        assert [ax.get_title() for ax in axes[0]] == [f"query {k}" for k in range(4)]
        assert [ax.get_ylabel() for ax in axes[:, 0]] == ["high", "wrist"]
        assert fig._suptitle.get_text().endswith("(mean over heads)" if head is None else "(head 2)")


def test_depth_panel_rows_share_one_scale_and_blank_the_far_plane(tmp_path, saved_figures):
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8, generator=g)
    measured = torch.rand(2, 28, 28, generator=g) + 0.5
    measured[1] += 3.0  # view 1 is further away: its own scale
    measured[:, :5] = 100.0  # far plane, beyond max_depth
    predicted = torch.rand(2, 28, 28, generator=g) + 0.4
    predicted[1] += 3.0
    depth_panel(rgb, measured, predicted, tmp_path / "d.png", size=28, max_depth=20.0, camera_names=["a", "b"])
    (fig,) = saved_figures
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == ["a: RGB", "measured depth", "predicted depth",
                                                 "b: RGB", "measured depth", "predicted depth"]
    assert len(fig.axes) == 6 + 2  # one colorbar per row
    for v in range(2):
        rgb_ax, meas_ax, pred_ax = panels[3 * v : 3 * v + 3]
        np.testing.assert_array_equal(rgb_ax.images[0].get_array(), gep_view(rgb, 28)[v].numpy())
        meas = np.ma.filled(meas_ax.images[0].get_array().astype(float), np.nan)
        assert np.isnan(meas[:5]).all() and np.isfinite(meas[5:]).all()  # far plane blank, the rest drawn
        np.testing.assert_allclose(meas[5:], preprocess_depth(measured, 28)[v, 5:].numpy())
        np.testing.assert_allclose(np.asarray(pred_ax.images[0].get_array()), predicted[v].numpy())
        valid = np.concatenate([predicted[v].numpy().ravel(), measured[v, 5:].numpy().ravel()])
        scale = tuple(np.percentile(valid, [2, 98]))
        assert meas_ax.images[0].get_clim() == pred_ax.images[0].get_clim() == pytest.approx(scale)
    assert panels[1].images[0].get_clim()[1] < panels[4].images[0].get_clim()[0]  # per-row scales


def test_training_curves_plot_the_logged_values(tmp_path, saved_figures):
    for run, scale in (("r1", 1.0), ("r2", 2.0)):
        (tmp_path / run / "scalars").mkdir(parents=True)
        rows = ["step,value"] + [f"{10 * i},{scale / (i + 1)}" for i in range(20)] + ["190,0.01"]  # resumed step
        (tmp_path / run / "scalars" / "loss.csv").write_text("\n".join(rows) + "\n")
        (tmp_path / run / "scalars" / "lr.csv").write_text("".join(f"{i},{scale * 1e-3}\n" for i in range(5)))
    training_curves([tmp_path / "r1", tmp_path / "r2"], tmp_path / "c.png", scalars=["loss", "lr"], labels=["a", "b"])
    (fig,) = saved_figures
    loss_ax, lr_ax = fig.axes
    assert (loss_ax.get_ylabel(), loss_ax.get_yscale(), lr_ax.get_ylabel(), lr_ax.get_yscale()) == ("loss", "log", "lr", "linear")
    for line, scale in zip(loss_ax.get_lines(), (1.0, 2.0)):
        np.testing.assert_array_equal(line.get_xdata(), np.arange(0, 200, 10))
        want = [scale / (i + 1) for i in range(19)] + [0.01]  # the resumed step's value replaces the first
        np.testing.assert_allclose(line.get_ydata(), want)
    np.testing.assert_allclose(lr_ax.get_lines()[1].get_ydata(), [2e-3] * 5)
    assert [t.get_text() for t in loss_ax.get_legend().get_texts()] == ["a", "b"]


def test_depth_panel_of_a_gep_file(tmp_path):
    """`figures depth --gep FILE`: a DA-V2 weight file's depth of a task's reset frame, no policy needed."""
    from geoalign_rl.cli import main
    from geoalign_rl.diagnostics.figures import gep_depth_inputs
    from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2, save_state_dict
    from geoalign_rl.models.preprocess import preprocess_images

    torch.manual_seed(0)
    model = load_depth_anything_v2(None).eval()
    save_state_dict(model, tmp_path / "gep.pth")
    x = gep_depth_inputs(tmp_path / "gep.pth", "aloha/plate_top", seed=2, size=28)
    V = len(x["camera_names"])
    assert x["rgb"].shape[:2] == (V, 3) and x["measured"].shape[0] == V and x["predicted"].shape == (V, 28, 28)
    with torch.no_grad():
        torch.testing.assert_close(x["predicted"], model(preprocess_images(x["rgb"], 28)).float())
    out = tmp_path / "depth.png"
    assert main(["figures", "depth", "--gep", str(tmp_path / "gep.pth"), "--task", "aloha/plate_top",
                 "--size", "28", "--out", str(out)]) == 0
    assert_nontrivial_png(out)
    with pytest.raises(SystemExit, match="exactly one of --ckpt"):
        main(["figures", "depth", "--task", "aloha/plate_top", "--out", str(out)])
    with pytest.raises(SystemExit, match="size=30 is invalid"):
        main(["figures", "depth", "--gep", str(tmp_path / "gep.pth"), "--task", "aloha/plate_top", "--size", "30",
              "--out", str(out)])
