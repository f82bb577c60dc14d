"""The trainer resumes exactly, saves on Ctrl-C, refuses a mismatched config, and logs metrics."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.trainer import Trainer, cosine_with_warmup


class NoisyRegression(LossModule):
    """A loss with its own randomness (dropout and noise), like the flow-matching loss."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Dropout(0.2), torch.nn.Linear(16, 1))

    def forward(self, td):
        noise = torch.randn_like(td["y"]) * 0.1
        return TensorDict({"loss_mse": ((self.net(td["x"]) - td["y"] - noise) ** 2).mean()}, [])


def sample(g, n):
    x = torch.randn(n, 4, generator=g)
    return TensorDict({"x": x, "y": x.sum(-1, keepdim=True)}, [n])


class Interrupt:
    """Raises KeyboardInterrupt on the `at`-th sample call, like Ctrl-C mid-run."""

    def __init__(self, at):
        self.calls, self.at = 0, at

    def __call__(self, g, n):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt
        return sample(g, n)


def cfg(**kw):
    return TrainConfig.from_preset("tiny", steps=12, ckpt_every=5, log_every=1, **kw)


def test_interrupted_run_resumes_to_the_same_weights(tmp_path):
    straight = NoisyRegression()
    Trainer(straight, sample, cfg(), tmp_path / "a", show_progress=False).train()

    resumed = NoisyRegression()
    with pytest.raises(KeyboardInterrupt):
        Trainer(resumed, Interrupt(at=8), cfg(), tmp_path / "b", show_progress=False).train()
    state = torch.load(tmp_path / "b" / "checkpoints" / "last.pt", weights_only=True)
    assert state["step"] == 7  # Ctrl-C saved the last finished step, not only the interval one
    resumed = NoisyRegression()  # a fresh process would start from scratch weights
    out = Trainer(resumed, sample, cfg(), tmp_path / "b", show_progress=False).train()
    assert out["step"] == 12
    for (name, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), name
    assert (tmp_path / "b" / "loss.png").exists()
    assert (tmp_path / "b" / "scalars" / "loss.csv").exists()


def test_resume_refuses_another_config(tmp_path):
    Trainer(NoisyRegression(), sample, cfg(), tmp_path, show_progress=False).train()
    with pytest.raises(ValueError, match=r"different TrainConfig \(fields \['lr'\]\)"):
        Trainer(NoisyRegression(), sample, cfg(lr=0.5), tmp_path, show_progress=False).train()


def test_loss_goes_down(tmp_path):
    model = NoisyRegression()
    with torch.no_grad():
        first = float(model(sample(torch.Generator().manual_seed(1), 256))["loss_mse"])
    Trainer(model, sample, TrainConfig.from_preset("tiny", steps=150, lr=1e-2), tmp_path, show_progress=False).train()
    model.eval()
    assert float(model(sample(torch.Generator().manual_seed(1), 256))["loss_mse"]) < 0.2 * first


def test_schedule_shape():
    values = [cosine_with_warmup(s, 100, 5) for s in range(100)]
    assert values[4] == 1.0 and values[0] == 0.2
    assert all(a >= b for a, b in zip(values[5:], values[6:]))


def test_a_second_process_on_the_same_run_dir_is_refused(tmp_path):
    import multiprocessing

    from geoalign_rl.run_lock import RunLockedError, run_lock

    ctx = multiprocessing.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    holder = ctx.Process(target=_hold_lock, args=(str(tmp_path), ready, release))
    holder.start()
    try:
        assert ready.wait(60)
        with pytest.raises(RunLockedError, match="in use by another process"):
            Trainer(NoisyRegression(), sample, cfg(), tmp_path, show_progress=False).train()
        assert not (tmp_path / "checkpoints").exists()  # refused before anything was written
    finally:
        release.set()
        holder.join(60)
    with run_lock(tmp_path):  # released when the holder exits
        pass


def _hold_lock(run_dir, ready, release):
    from geoalign_rl.run_lock import run_lock

    with run_lock(run_dir):
        ready.set()
        release.wait(60)


def test_resuming_a_finished_run_reports_its_final_loss(tmp_path):
    first = Trainer(NoisyRegression(), sample, cfg(), tmp_path, show_progress=False).train()
    again = Trainer(NoisyRegression(), sample, cfg(), tmp_path, show_progress=False).train()
    assert again["step"] == 12 and again["loss"] == first["loss"]


def test_ema_weights_resume_exactly_and_lag_the_raw_weights(tmp_path):
    straight = NoisyRegression()
    a = Trainer(straight, sample, cfg(ema_decay=0.9), tmp_path / "a", show_progress=False)
    a.train()
    ema = a.averaged_state_dict()
    raw = straight.state_dict()
    assert any(not torch.equal(ema[k], raw[k]) for k in raw)  # an average, not the last weights

    with pytest.raises(KeyboardInterrupt):
        Trainer(NoisyRegression(), Interrupt(at=8), cfg(ema_decay=0.9), tmp_path / "b", show_progress=False).train()
    b = Trainer(NoisyRegression(), sample, cfg(ema_decay=0.9), tmp_path / "b", show_progress=False)
    b.train()
    for k, v in b.averaged_state_dict().items():  # the average resumes with the run
        torch.testing.assert_close(v, ema[k], rtol=0, atol=0)


def test_ema_copies_integer_buffers_instead_of_averaging_them(tmp_path):
    """Averaging a long index buffer truncates it (7 * 0.999 + 7 * 0.001 -> 6): the EMA must copy it."""
    loss = NoisyRegression()
    loss.register_buffer("index", torch.arange(13))
    trainer = Trainer(loss, sample, cfg(ema_decay=0.999), tmp_path, show_progress=False)
    trainer.train()
    assert trainer.averaged_state_dict()["index"].tolist() == list(range(13))
