"""Every notebook in notebooks/ runs top to bottom (nbclient, a kernel on this test's interpreter) and
prints what it must: the shapes it builds, a finite training loss that went down, an episode table."""

from __future__ import annotations

import ast
import csv
import math
import re
import shutil
import sys
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[2] / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def kernel_name(tmp_path_factory):
    """A kernelspec pointing at ``sys.executable`` (the venv), found first on ``JUPYTER_PATH``."""
    from ipykernel.kernelspec import install

    prefix = tmp_path_factory.mktemp("kernel")
    install(kernel_name="geoalign-test", prefix=str(prefix))
    mp = pytest.MonkeyPatch()
    mp.setenv("JUPYTER_PATH", str(prefix / "share" / "jupyter"))
    mp.setenv("MPLBACKEND", "Agg")
    # A fresh Jupyter has none of the render settings `import geoalign_rl` made in this process:
    # the notebooks must set them themselves (by importing geoalign_rl before torchrl).
    for name in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "VK_ICD_FILENAMES"):
        mp.delenv(name, raising=False)
    from jupyter_client.kernelspec import KernelSpecManager

    spec = KernelSpecManager().get_kernel_spec("geoalign-test")
    assert Path(spec.argv[0]).resolve() == Path(sys.executable).resolve(), spec.argv
    yield "geoalign-test"
    mp.undo()


def test_the_four_notebooks_exist():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04"]


def _shape(text: str, label: str) -> tuple[int, ...]:
    """The tuple printed right after ``label`` (e.g. ``chunk (1, 4, 14)``)."""
    m = re.search(re.escape(label) + r"\s*(\([\d, ]*\))", text)
    assert m, f"{label!r} not printed in:\n{text}"
    return tuple(ast.literal_eval(m.group(1)))


def _matrix(text: str, label: str) -> list[list[float]]:
    """The ``tensor([[...]])`` printed after ``label``."""
    m = re.search(re.escape(label) + r"\s*tensor\((\[.*?\]\])\)", text, re.S)
    assert m, f"{label!r} not printed in:\n{text}"
    return ast.literal_eval(m.group(1))


def check_01(text: str, images: int, run_dir: Path) -> None:
    # tiny config on ALOHA: H=4 chunks of 14-D actions, K=4 geometry tokens of d_v=16, attention [B, heads, K, V, h, w]
    assert _shape(text, "chunk") == (1, 4, 14)
    assert _shape(text, "geometry tokens") == (1, 4, 16)
    assert _shape(text, "attention") == (1, 2, 4, 2, 4, 4)
    assert re.search(r"[\d,]+ parameters, the same as make_policy\(cfg\)", text)
    batches = re.findall(r"batch (\d): \((\d+), (\d+)\) steps, reward sum (\S+), success (True|False)", text)
    assert [(b, n, t) for b, n, t, *_ in batches] == [("0", "1", "8"), ("1", "1", "8")], text
    assert all(math.isfinite(float(r)) for _, _, _, r, _ in batches)


def check_02(text: str, images: int, run_dir: Path) -> None:
    assert re.search(r"rgb \(2, 3, 56, 56\) torch\.uint8", text)
    assert _shape(text, "measured depth") == (2, 56, 56)
    # 56x56 input -> 2 * 56 / 14 = 8 cells a side, 96 stage-1 channels; Phi has V * 8 * 8 = 128 tokens of d_g = 32
    assert _shape(text, "features") == (1, 2, 96, 8, 8)
    assert _shape(text, "projected grid Phi") == (1, 128, 32)
    stds = ast.literal_eval(re.search(r"per-channel std of view 0: tensor\((\[.*?\])\)", text).group(1))
    assert len(stds) == 6 and all(v > 0 for v in stds)  # not a constant grid
    metrics = ast.literal_eval(re.search(r"(\{'abs_rel'.*?\})", text).group(1))
    assert {"abs_rel", "rmse", "delta1"} <= set(metrics) and all(math.isfinite(v) for v in metrics.values())
    assert 0.0 <= metrics["delta1"] <= metrics["delta2"] <= metrics["delta3"] <= 1.0
    assert images == 1  # the depth panel


def check_03(text: str, images: int, run_dir: Path) -> None:
    assert _shape(text, "attention") == (2, 4, 2, 4, 4)  # [heads, K, V, h, w]
    sums = _matrix(text, "sums over views and cells:")
    assert len(sums) == 2 and all(len(r) == 4 and all(abs(v - 1) < 1e-3 for v in r) for r in sums)
    shares = _matrix(text, "share of each view per query (mean over heads):")
    assert len(shares) == 4 and all(len(r) == 2 and abs(sum(r) - 1) < 1e-3 for r in shares)
    change = float(re.search(r"geoalign: attention change (\S+)", text).group(1))
    fixed = float(re.search(r"no_state_queries: attention change (\S+)", text).group(1))
    assert change > 1e-4 and fixed == 0.0  # state queries move the attention; learned slots do not
    assert images == 1  # the attention panel


def check_04(text: str, images: int, run_dir: Path) -> None:
    assert re.search(r"CollectReport\(.*episodes=2, attempts=\d+, added=2\)", text), text
    steps, losses = zip(*((int(a), float(b)) for a, b in csv.reader((run_dir / "run" / "scalars" / "loss.csv").open())))
    assert steps == (2, 4, 6) and all(math.isfinite(v) for v in losses)
    assert losses[-1] < losses[0], losses  # the training loss went down over the 6 steps
    assert int(re.search(r"run/policy (\d+) trainable parameters", text).group(1)) > 0
    records = re.findall(r"EpisodeRecord\(task='aloha/plate_top', seed=(\d+), success=(True|False), steps=(\d+)", text)
    assert [int(s) for s, _, _ in records] == [100, 101]  # seed=100, two episodes, in seed order
    assert all(int(n) == 16 if ok == "False" else 1 <= int(n) <= 16 for _, ok, n in records)  # max_episode_steps=16
    table = [line for line in text.splitlines() if line.startswith("|")]  # success rate in percent [Wilson 95%]
    assert table[0] == "| Variant | plate_top | Average |" and table[1] == "| --- | --- | --- |"
    rate = 100 * sum(ok == "True" for _, ok, _ in records) / 2
    m = re.fullmatch(r"\| geoalign \| (\S+) \[(\S+), (\S+)\] \| (\S+) \[\S+, \S+\] \|", table[2])
    assert m, table
    assert float(m.group(1)) == rate == float(m.group(4)) and float(m.group(2)) <= rate <= float(m.group(3))
    assert images == 1  # the training curves


CHECKS = {"01": check_01, "02": check_02, "03": check_03, "04": check_04}
BROKEN: dict[str, str] = {}  # notebook number -> why it is expected to fail (xfail, strict)


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.xfail(reason=BROKEN[p.stem[:2]], strict=True)) if p.stem[:2] in BROKEN else p
     for p in NOTEBOOKS],
    ids=lambda p: p.stem,
)
def test_notebook_runs(path, tmp_path, kernel_name):
    import nbformat
    from nbclient import NotebookClient

    work = tmp_path / path.name
    shutil.copy(path, work)
    nb = nbformat.read(work, as_version=4)
    NotebookClient(nb, kernel_name=kernel_name, timeout=120, resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    images = sum("image/png" in o.get("data", {}) for o in outputs if o.output_type == "display_data")
    CHECKS[path.stem[:2]](printed, images, tmp_path)
