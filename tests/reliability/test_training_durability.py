"""A training run survives crashes, full disks and damaged checkpoints with its records intact."""

from __future__ import annotations

import contextlib
import errno
import gc
import os
import shutil
import subprocess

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


def leftovers(run_dir):
    """Temporary files anywhere in the run directory."""
    return sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*") if ".tmp" in p.name)


def test_a_full_disk_while_checkpointing_names_the_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    run = tmp_path / "run"
    make_trainer(run, CrashingSample()).train(stop_after=4)
    checkpoint = run / "checkpoints" / "last.pt"
    before = checkpoint.read_bytes()

    def full_disk(obj, f):  # torch.save that runs out of space half-way through
        with contextlib.ExitStack() as stack:
            if isinstance(f, (str, os.PathLike)):
                f = stack.enter_context(open(f, "wb"))
            f.write(b"half a checkpoint")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError) as info:
        make_trainer(run, CrashingSample()).train()
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC
    assert str(checkpoint) in message and "no space left on device" in message and "\n" not in message
    assert leftovers(run) == []
    assert checkpoint.read_bytes() == before  # the last good checkpoint is kept


@pytest.fixture
def tiny_filesystem(tmp_path):
    """A 256 KiB tmpfs at ``tmp_path / "tiny"`` (needs root, or CAP_SYS_ADMIN)."""
    mount_point = tmp_path / "tiny"
    mount_point.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a size-limited tmpfs needs root")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount_point)],
                          capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount_point
    finally:
        gc.collect()  # the failed run's metric files, held open by its logger
        if subprocess.run(["umount", str(mount_point)], capture_output=True).returncode:
            subprocess.run(["umount", "-l", str(mount_point)], check=False)  # detached once the last file closes


def test_a_real_full_disk_while_checkpointing(tiny_filesystem):
    run = tiny_filesystem / "run"
    # w, and Adam's two moments: 1.2 MB of checkpoint for a 256 KiB file system
    trainer = make_trainer(run, CrashingSample(size=100_000), size=100_000, steps=4, val_every=100)
    with pytest.raises(OSError) as info:
        trainer.train()
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC
    assert str(run / "checkpoints" / "last.pt") in message and "no space left on device" in message
    assert leftovers(run) == []


@pytest.mark.parametrize("damage", ["random bytes", "truncated", "empty", "not a checkpoint"])
def test_a_damaged_checkpoint_is_refused_by_name(tmp_path, damage):
    run = tmp_path / "run"
    make_trainer(run, CrashingSample()).train(stop_after=4)
    checkpoint = run / "checkpoints" / "last.pt"
    good = checkpoint.read_bytes()
    if damage == "random bytes":
        checkpoint.write_bytes(bytes(torch.randint(0, 256, (len(good),), generator=torch.Generator().manual_seed(0),
                                                   dtype=torch.uint8).tolist()))
    elif damage == "truncated":
        checkpoint.write_bytes(good[: len(good) // 2])
    elif damage == "empty":
        checkpoint.write_bytes(b"")
    else:
        torch.save({"weights": torch.zeros(3)}, checkpoint)
    with pytest.raises(ValueError) as info:
        make_trainer(run, CrashingSample()).train()
    message = str(info.value)
    assert message.startswith(f"{checkpoint} is not a readable training checkpoint (")
    assert message.endswith("): delete it to start over, or restore it") and "\n" not in message
