"""Post-training: loss goes down, checkpoints are official-layout, Ctrl-C resumes to the same weights."""

from __future__ import annotations

import json

import pytest
import torch

import geoalign_rl.geometry.train as train_mod
from geoalign_rl.config import ConfigError
from geoalign_rl.geometry.train import PostTrainConfig, constant_baseline, evaluate, load_batch, post_train
from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2


def cfg(**kw) -> PostTrainConfig:
    base = dict(image_size=28, epochs=2, batch_size=4, lr_encoder=1e-4, lr_depth=1e-3, precision="float32",
                log_interval=1, val_interval=100, ckpt_interval=100)  # fmt: skip
    return PostTrainConfig.from_preset("cpu", **{**base, **kw})


def test_presets():
    paper = PostTrainConfig.from_preset("paper")
    assert (paper.weight_decay, paper.beta1, paper.beta2, paper.silog_lambda, paper.hflip_prob, paper.seed) == (0.01, 0.9, 0.999, 0.5, 0.5, 42)
    assert (paper.min_depth, paper.max_depth, paper.image_size) == (0.001, 20.0, 518)
    with pytest.raises(ConfigError, match="image_size=100"):
        PostTrainConfig(image_size=100)


def test_load_batch_flip(tiny_dataset):
    x, d = load_batch(tiny_dataset, [0, 1], 28)
    xf, df = load_batch(tiny_dataset, [0, 1], 28, flip=torch.tensor([True, False]).numpy())
    assert x.shape == (2, 3, 28, 28) and d.shape == (2, 28, 28)
    torch.testing.assert_close(xf[0], x[0].flip(-1))
    torch.testing.assert_close(df[1], d[1])


def test_post_training_lowers_the_loss_and_writes_a_run(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    path = post_train(cfg(epochs=3), tiny_dataset.path, run)
    logs = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in logs if "loss" in r]
    assert len(losses) == 3 * (tiny_dataset.frames("train").size // 4)
    assert min(losses[-3:]) < losses[0]
    assert any("val" in r for r in logs)
    lrs = [r["lr_depth"] for r in logs if "lr_depth" in r]
    assert lrs[0] > lrs[len(lrs) // 2] > lrs[-1]  # cosine decay
    after, before = load_depth_anything_v2(path), load_depth_anything_v2(run / "before.pth")  # official layout
    m_after = evaluate(after, tiny_dataset, "train", 28)
    m_before = evaluate(before, tiny_dataset, "train", 28)
    assert m_after["abs_rel"] < m_before["abs_rel"] and m_after["delta1"] > m_before["delta1"]
    assert set(constant_baseline(tiny_dataset, "test", 28)) >= {"abs_rel", "delta1"}


def test_interrupt_then_resume_gives_the_same_weights(tiny_dataset, tmp_path, monkeypatch):
    reference = load_depth_anything_v2(post_train(cfg(epochs=1), tiny_dataset.path, tmp_path / "ref"))
    calls = {"n": 0}
    real = train_mod.silog_loss

    def interrupting(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(train_mod, "silog_loss", interrupting)
    with pytest.raises(KeyboardInterrupt):
        post_train(cfg(epochs=1), tiny_dataset.path, tmp_path / "run")
    state = torch.load(tmp_path / "run" / "train_state.pt", weights_only=True)
    assert state["step"] == 3  # the interrupted step is the only one lost
    monkeypatch.setattr(train_mod, "silog_loss", real)
    resumed = load_depth_anything_v2(post_train(cfg(epochs=1), tiny_dataset.path, tmp_path / "run"))
    for (k, a), b in zip(reference.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6, msg=k)
    with pytest.raises(ValueError, match="different config"):
        post_train(cfg(batch_size=2), tiny_dataset.path, tmp_path / "run")


class _Killed(BaseException):
    """Stands for SIGKILL: no handler of post_train runs for it (no checkpoint on the way out)."""


@pytest.mark.slow  # 21 s; test_interrupt_then_resume_gives_the_same_weights covers resuming by default
def test_kill_between_checkpoints_resumes_to_identical_weights_and_log(tiny_dataset, tmp_path, monkeypatch):
    config = cfg(epochs=2, ckpt_interval=2)  # 2 x 4 steps, a checkpoint every 2
    reference = load_depth_anything_v2(post_train(config, tiny_dataset.path, tmp_path / "ref"))
    calls = {"n": 0}
    real = train_mod.silog_loss

    def killed_at_step_6(*a, **k):
        calls["n"] += 1
        if calls["n"] == 6:  # steps 1-5 done, the last checkpoint at step 4
            raise _Killed
        return real(*a, **k)

    monkeypatch.setattr(train_mod, "silog_loss", killed_at_step_6)
    with pytest.raises(_Killed):
        post_train(config, tiny_dataset.path, tmp_path / "run")
    assert torch.load(tmp_path / "run" / "train_state.pt", weights_only=True)["step"] == 4
    monkeypatch.setattr(train_mod, "silog_loss", real)
    resumed = load_depth_anything_v2(post_train(config, tiny_dataset.path, tmp_path / "run"))
    for (k, a), b in zip(reference.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), k  # bit for bit
    ref_state = torch.load(tmp_path / "ref" / "train_state.pt", weights_only=True)
    run_state = torch.load(tmp_path / "run" / "train_state.pt", weights_only=True)
    assert ref_state["step"] == run_state["step"] == 8 and ref_state["scheduler"] == run_state["scheduler"]
    for a, b in zip(ref_state["optimizer"]["state"].values(), run_state["optimizer"]["state"].values()):
        assert all(torch.equal(a[n], b[n]) for n in ("exp_avg", "exp_avg_sq"))

    def records(run):  # the log without wall-clock times
        lines = (tmp_path / run / "log.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in lines]

    assert records("run") == records("ref")  # the steps logged after the checkpoint are not repeated
