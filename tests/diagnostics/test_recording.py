"""Rerun recordings of episodes: the API and `geoalign eval --record`, checked with `rerun rrd verify`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from geoalign_rl.diagnostics.recording import attention_overlay, predicted_depth, record_episode

RERUN = Path(sys.executable).with_name("rerun")


def rrd_entities(path: Path) -> str:
    """Verifies ``path`` with the rerun CLI and returns the text of ``rerun rrd print``."""
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert "1 file verified without error" in verify.stderr + verify.stdout
    printed = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=60)
    assert printed.returncode == 0, printed.stderr
    return printed.stdout + printed.stderr


def test_record_episode_writes_every_stream(tmp_path, aloha_env, aloha_actor):
    env = aloha_env(max_episode_steps=5)
    actor = aloha_actor()
    rec = record_episode(env, actor, tmp_path / "ep.rrd", seed=3, replan_every=2)
    assert (rec.seed, rec.steps, rec.replans) == (3, 5, 3)  # the env's 5-step budget ends it; chunks at 0, 2, 4
    assert Path(rec.path).stat().st_size > 10_000
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was moved into place
    text = rrd_entities(tmp_path / "ep.rrd")
    cfg = actor.config
    expected = ["/state", "/action/chunk", "/action/executed", "/reward", "/success", "/attention/weights"]
    for cam in cfg.camera_names:
        expected += [f"/camera/{cam}/rgb", f"/camera/{cam}/depth", f"/gep/{cam}/rgb", f"/gep/{cam}/predicted_depth",
                     f"/gep/{cam}/measured_depth"]
        expected += [f"/attention/{cam}/q{k}/h{j}" for k in range(cfg.aligner.num_queries)
                     for j in range(cfg.aligner.num_heads)]
    missing = [e for e in expected if e not in text]
    assert not missing, missing


def test_max_steps_and_rgb_only(tmp_path, aloha_env, aloha_actor):
    env = aloha_env()
    rec = record_episode(env, aloha_actor("rgb_only"), tmp_path / "rgb.rrd", seed=0, max_steps=2)
    assert rec.steps == 2
    text = rrd_entities(tmp_path / "rgb.rrd")
    assert "/camera/cam_high/rgb" in text and "/gep/" not in text and "/attention/" not in text


def test_bad_arguments_are_named(tmp_path, aloha_env, aloha_actor):
    env = aloha_env()
    with pytest.raises(ValueError, match="replan_every=9"):
        record_episode(env, aloha_actor(), tmp_path / "x.rrd", replan_every=9)
    from geoalign_rl.policy.actor import make_policy

    plain = make_policy(aloha_actor().config)  # without keep_intermediates: no attention to record
    with pytest.raises(KeyError, match="keep_intermediates=True"):
        record_episode(env, plain, tmp_path / "x.rrd", max_steps=2)
    assert not list(tmp_path.iterdir())  # the half-written recording was removed
    with pytest.raises(ValueError, match="no GEP branch"):
        predicted_depth(aloha_actor("rgb_only"), torch.zeros(1, 3, 28, 28, dtype=torch.uint8))


def test_predicted_depth_is_metric_and_attention_overlay_marks_the_peak(aloha_actor):
    depth = predicted_depth(aloha_actor(), torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8))
    assert depth.shape == (2, 28, 28) and torch.isfinite(depth).all() and (depth >= 0).all()
    heat = np.zeros((2, 2))
    heat[1, 0] = 1.0
    img = attention_overlay(np.zeros((4, 4, 3), np.uint8), heat)
    assert img[2:, :2].mean() > img[:2, 2:].mean()  # the attended cell is brighter than the others


def test_eval_cli_records_the_first_seeds(tmp_path, aloha_actor):
    from geoalign_rl.cli import main
    from geoalign_rl.policy.checkpoint import save_policy

    save_policy(aloha_actor(), tmp_path / "policy")
    out = tmp_path / "eval"
    code = main(["eval", "--ckpt", str(tmp_path / "policy"), "--task", "aloha/plate_top", "--episodes", "2",
                 "--max-steps", "3", "--seed", "5", "--record", "1", "--out", str(out)])
    assert code == 0
    assert sorted(p.name for p in (out / "recordings").iterdir()) == ["aloha_plate_top_seed5.rrd"]
    assert "/attention/weights" in rrd_entities(out / "recordings" / "aloha_plate_top_seed5.rrd")


def test_eval_record_needs_a_checkpoint(tmp_path):
    from geoalign_rl.cli import main

    with pytest.raises(SystemExit, match="--record needs --ckpt"):
        main(["eval", "--random", "--task", "aloha/plate_top", "--record", "1", "--out", str(tmp_path)])


def test_a_recording_replays_the_evaluated_episode(tmp_path, aloha_env, aloha_actor):
    """Same seed, deterministic policy, same replanning: the recording is the episode `evaluate` counted."""
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.replanning import ReplanningPolicy

    env = aloha_env(max_episode_steps=6)
    actor = aloha_actor()
    with torch.inference_mode():
        (evaluated,) = evaluate(env, ReplanningPolicy(actor), seeds=[4])
    rec = record_episode(env, actor, tmp_path / "ep.rrd", seed=4)
    assert (rec.steps, rec.success) == (evaluated.steps, evaluated.success)
    assert rec.episode_return == pytest.approx(evaluated.episode_return, rel=1e-5, abs=1e-7)


def test_an_ensembled_recording_executes_the_evaluated_actions(tmp_path, aloha_env, aloha_actor):
    """With ACT temporal ensembling the recording sends the env the actions `evaluate` sent, step for step."""
    from unittest.mock import patch

    from geoalign_rl import keys
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.replanning import ReplanningPolicy

    env = aloha_env(max_episode_steps=6)
    actor = aloha_actor().set_inference(ensemble_decay=0.01)
    sent: dict[str, list[torch.Tensor]] = {}

    def capturing(name):
        original, seen = env._step, sent.setdefault(name, [])

        def step(td):
            seen.append(td.get(keys.ACTION).reshape(-1).clone())
            return original(td)

        return patch.object(env, "_step", step)

    with capturing("evaluated"), torch.inference_mode():
        evaluate(env, ReplanningPolicy(actor), seeds=[4])
    with capturing("recorded"):
        rec = record_episode(env, actor, tmp_path / "ens.rrd", seed=4)
    with capturing("chunked"):
        record_episode(env, aloha_actor(), tmp_path / "chunked.rrd", seed=4, replan_every=4)  # no ensembling
    assert rec.replans == rec.steps == 6  # a chunk every step
    torch.testing.assert_close(torch.stack(sent["recorded"]), torch.stack(sent["evaluated"]))
    assert not torch.allclose(torch.stack(sent["chunked"]), torch.stack(sent["evaluated"]))
