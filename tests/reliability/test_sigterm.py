"""SIGTERM (kill, timeout, a scheduler's preemption) saves a training checkpoint as Ctrl-C does.

Run as a script (``python test_sigterm.py RUN_DIR``) this file is the training process the test kills.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.trainer import Trainer, load_train_state

REPO = Path(__file__).resolve().parents[2]


class Quadratic(LossModule):
    """The trainer module's docstring example: fit ``w`` to zeros."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(3))

    def forward(self, td):
        return TensorDict({"loss_fit": ((self.w - td["x"]) ** 2).mean()}, [])


class SlowSample:
    """Zeros batches, ~0.05 s each, so a run lasts long enough to be killed; counts its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, g, n):
        self.calls += 1
        time.sleep(0.05)
        return TensorDict({"x": torch.zeros(n, 3)}, [n])


def make_trainer(run_dir, sample):
    cfg = TrainConfig.from_preset("tiny", steps=10000, ckpt_every=100000)  # no periodic checkpoint in reach
    return Trainer(Quadratic(), sample, cfg, run_dir, show_progress=False)


def test_sigterm_saves_last_pt_and_the_rerun_resumes_from_it(tmp_path):
    run_dir = tmp_path / "run"
    stderr = tmp_path / "stderr.txt"
    with open(stderr, "w") as err:
        proc = subprocess.Popen([sys.executable, __file__, str(run_dir)], cwd=REPO, stderr=err)
    try:
        loss_csv = run_dir / "scalars" / "loss.csv"
        deadline = time.monotonic() + 180  # imports alone take a while on a loaded 2-core machine
        while not (loss_csv.exists() and loss_csv.read_text().strip()):
            assert proc.poll() is None, f"training exited early ({proc.returncode}): {stderr.read_text()}"
            assert time.monotonic() < deadline, f"no metric row in 180 s: {stderr.read_text()}"
            time.sleep(0.1)
        time.sleep(0.5)  # a few more steps, so the saved step is past the first metric row
        proc.send_signal(signal.SIGTERM)
        returncode = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = stderr.read_text()
    assert returncode != 0, log
    checkpoint = run_dir / "checkpoints" / "last.pt"
    assert checkpoint.exists(), log
    saved = int(load_train_state(checkpoint)["step"])
    assert saved >= 5, log  # at least the first metric row's step (tiny: log_every=5)
    assert f"interrupted: saved step {saved}" in log, log

    sample = SlowSample()
    rerun = make_trainer(run_dir, sample)
    assert rerun.resume() and rerun.step == saved
    result = make_trainer(run_dir, sample).train(stop_after=saved + 2)
    assert result["step"] == saved + 2 and sample.calls == 2  # two new steps, not a run from step 0


def test_the_sigterm_handler_is_restored_after_training(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    assert make_trainer(tmp_path / "run", SlowSample()).train(stop_after=2)["step"] == 2
    assert signal.getsignal(signal.SIGTERM) is before


def test_training_off_the_main_thread_still_works(tmp_path):
    # Python installs signal handlers only on the main thread: elsewhere the trainer must not try.
    result, errors = {}, []

    def run():
        try:
            result.update(make_trainer(tmp_path / "run", SlowSample()).train(stop_after=2))
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    thread = threading.Thread(target=run)
    thread.start()
    thread.join(timeout=120)
    assert not errors and result["step"] == 2, errors


if __name__ == "__main__":
    torch.set_num_threads(1)
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    make_trainer(sys.argv[1], SlowSample()).train()
