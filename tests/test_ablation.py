"""`geoalign ablate` end to end at toy scale: two variants, every stage, a resume that redoes nothing."""

from __future__ import annotations

import json
import shutil
import time

import pytest
import torch

from geoalign_rl.ablation import AblationConfig, run_ablation
from geoalign_rl.policy.actor import TINY_COMPONENTS

TINY_POLICY = TINY_COMPONENTS  # the tiny test policy's component sizes


def toy_config(**kw):
    values = dict(
        tasks=("aloha/plate_top",), variants=("rgb_only", "no_post_training"), regime=None, num_demos=2,
        image_size=28, gep_render_episodes=20, gep_frames_per_episode=1, gep_epochs=1, gep_image_size=28,
        train_preset="tiny", steps=2, policy_overrides=TINY_POLICY, episodes=2, max_steps=3, latency_calls=2)
    return AblationConfig.from_preset("cpu", **{**values, **kw})


def test_ablation_runs_every_stage_and_resumes(tmp_path):
    results = run_ablation(toy_config(), tmp_path, show_progress=False)
    text = results.read_text()
    assert "| RGB-only backbone | " in text and "| w/o post-training | " in text
    assert "ms per action chunk" in text and "post-trained" in text
    assert (tmp_path / "cache" / "base" / "meta.json").exists()  # no_post_training read the base weights' cache
    assert not (tmp_path / "cache" / "post_trained").exists()  # no variant here used it
    for variant in ("rgb_only", "no_post_training"):
        lines = (tmp_path / "eval" / f"episodes.{variant}.jsonl").read_text().splitlines()
        assert sorted(json.loads(l)["seed"] for l in lines) == [1000, 1001]
        assert torch.load(tmp_path / "runs" / variant / "checkpoints" / "last.pt", weights_only=True)["step"] == 2
    mtime = (tmp_path / "runs" / "rgb_only" / "checkpoints" / "last.pt").stat().st_mtime

    run_ablation(toy_config(), tmp_path, show_progress=False)  # resume: nothing retrained or re-evaluated
    assert (tmp_path / "runs" / "rgb_only" / "checkpoints" / "last.pt").stat().st_mtime == mtime
    lines = (tmp_path / "eval" / "episodes.rgb_only.jsonl").read_text().splitlines()
    assert len(lines) == 2
    with pytest.raises(ValueError, match="other settings"):
        run_ablation(toy_config(episodes=3), tmp_path, show_progress=False)


def test_finished_variants_carry_over_without_checkpoints_and_fingerprints_guard_the_rest(tmp_path):
    run_ablation(toy_config(variants=("rgb_only",)), tmp_path, show_progress=False)
    assert "All variants finished." in (tmp_path / "RESULTS.md").read_text()
    assert json.loads((tmp_path / "eval" / "latency.rgb_only.json").read_text())  # the runtime table's samples
    fingerprints = json.loads((tmp_path / "fingerprints.json").read_text())
    assert set(fingerprints) == {"demos", "gep post_trained", "gep base"}

    shutil.rmtree(tmp_path / "runs")  # what moves to another machine: the small files, no checkpoints
    results = run_ablation(toy_config(variants=("rgb_only",)), tmp_path, show_progress=False)
    assert not (tmp_path / "runs").exists()  # finished from its log and latencies: nothing retrained
    assert "| RGB-only backbone | " in results.read_text()

    (tmp_path / "eval" / "latency.rgb_only.json").unlink()  # unfinished now, and its checkpoint is gone
    with pytest.raises(ValueError, match="checkpoint .* is gone"):
        run_ablation(toy_config(variants=("rgb_only",)), tmp_path, show_progress=False)

    (tmp_path / "fingerprints.json").write_text(json.dumps({**fingerprints, "demos": "0" * 64}))
    with pytest.raises(ValueError, match=r"\['demos'\] differ"):
        run_ablation(toy_config(variants=("rgb_only",)), tmp_path, show_progress=False)


def test_a_stage_interrupted_by_ctrl_c_keeps_its_minutes(tmp_path):
    from geoalign_rl.ablation import _Timings

    timings = _Timings(tmp_path / "timings.json")
    with timings.stage("train v"):
        pass
    with pytest.raises(KeyboardInterrupt):
        with timings.stage("train v"):
            time.sleep(0.05)
            raise KeyboardInterrupt
    again = _Timings(tmp_path / "timings.json")  # what a resumed invocation reads
    assert list(again.seconds) == ["train v"] and again.seconds["train v"] >= 0.05


def test_evaluation_seeds_among_the_demonstrations_are_refused_before_any_training(tmp_path):
    from geoalign_rl.config import ConfigError

    with pytest.raises(ConfigError, match=r"AblationConfig.eval_seed=1 is invalid: the evaluation seeds of "
                                          r"aloha/plate_top include 1 demonstration seeds \(1-1\)"):
        run_ablation(toy_config(eval_seed=1), tmp_path, show_progress=False)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "gep").exists()  # nothing trained
