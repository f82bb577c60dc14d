"""``train_policy`` with bad inputs: it fails before its first step, by name, and leaves the run free."""

from __future__ import annotations

import pytest

from geoalign_rl.policy.actor import TINY_COMPONENTS
from geoalign_rl.training.behavior_cloning import train_policy
from geoalign_rl.training.config import TrainConfig


def config(steps=2):
    return TrainConfig.from_preset("tiny", steps=steps, ckpt_every=2, log_every=1)


def test_a_run_that_fails_to_start_does_not_pin_its_settings(aloha_shaped_store, tmp_path):
    run = tmp_path / "run"
    with pytest.raises(FileNotFoundError):
        train_policy(aloha_shaped_store, run, variant="geoalign", train_config=config(), show_progress=False,
                     gep_checkpoint=str(tmp_path / "missing_gep.safetensors"), **TINY_COMPONENTS)
    assert not (run / "run.json").exists()
    policy_dir = train_policy(aloha_shaped_store, run, variant="geoalign", train_config=config(), show_progress=False,
                              **TINY_COMPONENTS)  # the corrected call, same run directory
    assert (policy_dir / "model.safetensors").is_file() and (run / "run.json").is_file()
