"""``train_policy`` with bad inputs: it fails before its first step, by name, and leaves the run free."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.cli import main
from geoalign_rl.demos import DemoStoreError, DemoWriter, validate_store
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


ROW_IMAGE = 3 * 28 * 28  # bytes of one cam_high frame in the aloha-shaped store (episodes of 12, 9, 15 frames)
ROW_STATE = 14 * 4  # bytes of one float32 state


@pytest.fixture
def store_copy(aloha_shaped_store, tmp_path):
    return Path(shutil.copytree(aloha_shaped_store, tmp_path / "demos"))


def patch_file(path, offset, data):
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(data)


def test_training_refuses_frames_changed_after_commit_by_episode(store_copy, tmp_path):
    image = store_copy / "frames" / "observation" / "image" / "cam_high.bin"
    with open(image, "r+b") as f:
        f.seek(12 * ROW_IMAGE + 100)  # inside episode_000001
        byte = f.read(1)
        f.seek(-1, 1)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(DemoStoreError) as info:
        train_policy(store_copy, tmp_path / "run", variant="rgb_only", train_config=config(), show_progress=False,
                     **TINY_COMPONENTS)
    message = str(info.value)
    assert "episode_000001: checksum mismatch" in message and "\n" not in message
    assert not (tmp_path / "run" / "run.json").exists()


def nan_store(root):
    """Two episodes; episode_000001's states hold a NaN (step 2) and an inf (step 4) from collection on."""
    from tensordict import TensorDict

    with DemoWriter(root) as writer:
        for seed in range(2):
            state = torch.randn(6, 14)
            if seed == 1:
                state[2, 3], state[4, 0] = float("nan"), float("inf")
            frames = {keys.STATE: state, keys.ACTION: torch.randn(6, 14),
                      ("next", keys.DONE): torch.arange(6).eq(5).unsqueeze(-1),
                      keys.image_key("cam_high"): torch.zeros(6, 3, 28, 28, dtype=torch.uint8)}
            writer.add_episode(TensorDict(frames, batch_size=[6]), task="aloha/plate_top", seed=seed, success=True,
                               instruction="place the red block on top of the plate")
    return root


def test_non_finite_states_are_reported_by_validate_info_and_train(tmp_path, capsys):
    root = nan_store(tmp_path / "demos")
    problems = [str(p) for p in validate_store(root)]
    assert problems == ["episode_000001: observation/state has 1 NaN and 1 inf values, at steps [2, 4]: "
                        "expected finite numbers"]
    assert main(["demos", "info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "warning: observation/state holds 1 NaN and 1 inf values (in episode_000001)" in out
    with pytest.raises(DemoStoreError, match="episode_000001: observation/state has 1 NaN"):
        train_policy(root, tmp_path / "run", variant="rgb_only", train_config=config(), show_progress=False,
                     **TINY_COMPONENTS)


def test_a_nan_written_into_a_state_after_commit_is_reported(store_copy, capsys):
    patch_file(store_copy / "frames" / "observation" / "state.bin", 25 * ROW_STATE + 8,
               torch.tensor([float("nan")]).numpy().tobytes())  # episode_000002 (rows 21-35), step 4
    problems = [str(p) for p in validate_store(store_copy)]
    assert "episode_000002: checksum mismatch: its frames changed on disk after they were committed" in problems
    assert ("episode_000002: observation/state has 1 NaN and 0 inf values, at steps [4]: expected finite numbers"
            in problems)
    assert main(["demos", "validate", str(store_copy)]) == 1
    assert "observation/state has 1 NaN" in capsys.readouterr().out
