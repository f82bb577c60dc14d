"""A training run survives crashes, full disks and damaged checkpoints with its records intact."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.trainer import Trainer


class Quadratic(LossModule):
    """The trainer module's docstring example: fit ``w`` to zeros."""

    def __init__(self, size=3):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(size))

    def forward(self, td):
        return TensorDict({"loss_fit": ((self.w - td["x"]) ** 2).mean()}, [])


class CrashingSample:
    """Zeros batches; the ``crash_at``-th call raises, as a process dying mid-run would stop it."""

    def __init__(self, crash_at=None, size=3):
        self.calls, self.crash_at, self.size = 0, crash_at, size

    def __call__(self, g, n):
        self.calls += 1
        if self.calls == self.crash_at:
            raise RuntimeError("the process died")
        return TensorDict({"x": torch.zeros(n, self.size)}, [n])


def make_trainer(run_dir, sample, size=3, **fields):
    cfg = TrainConfig.from_preset("tiny", **{"steps": 10, "log_every": 2, "ckpt_every": 4, "val_every": 3, **fields})
    return Trainer(Quadratic(size), sample, cfg, run_dir, show_progress=False,
                   validate=lambda module: {"val_w": float(module.w.abs().sum())})


def scalar_steps(run_dir):
    out = {}
    for path in sorted((run_dir / "scalars").glob("*.csv")):
        out[path.name] = [int(float(line.split(",")[0])) for line in path.read_text().splitlines()]
    return out


def test_a_resumed_run_logs_every_step_once(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(RuntimeError, match="died"):
        make_trainer(run, CrashingSample(crash_at=7)).train()  # logged 2, 4, 6; validated 3, 6; saved at 4
    # A torn row, as a kill in the middle of a write leaves it.
    with open(run / "scalars" / "loss.csv", "a") as f:
        f.write("7,0.1")
    result = make_trainer(run, CrashingSample()).train()
    assert result["step"] == 10
    steps = scalar_steps(run)
    assert {"loss.csv", "lr.csv", "samples_per_s.csv", "val_w.csv"} <= set(steps)
    for name, logged in steps.items():
        assert logged == sorted(set(logged)), f"{name} logs steps {logged}"
    assert steps["loss.csv"] == [2, 4, 6, 8, 10]
    assert steps["val_w.csv"] == [3, 6, 9, 10]
