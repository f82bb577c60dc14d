"""Checkpoints: safetensors + config round trip, strict refusal of mismatches, atomic files."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys, make_policy
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.checkpoint import CheckpointMismatchError, load_policy, load_weights, save_policy


def _obs(cfg):
    td = TensorDict({keys.image_key(c): torch.full((1, 3, 28, 28), 7, dtype=torch.uint8) for c in cfg.camera_names}, [1])
    td[keys.STATE] = torch.ones(1, cfg.state_dim)
    td[keys.INSTRUCTION] = "stack"
    return td


def test_round_trip_reproduces_the_policy(tmp_path, tiny_policy):
    actor = tiny_policy("no_state_queries")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        before = actor(_obs(actor.config))[keys.ACTION_CHUNK]
        actor.processor.fit(torch.randn(8, 5), torch.randn(8, 4, 3) * 5)
        assert not torch.allclose(actor(_obs(actor.config))[keys.ACTION_CHUNK], before)  # the stats are used
    save_policy(actor, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "model.safetensors"]  # no temp files left
    again = load_policy(tmp_path)
    assert again.config == actor.config and bool(again.processor.fitted)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(again(_obs(actor.config))[keys.ACTION_CHUNK], actor(_obs(actor.config))[keys.ACTION_CHUNK])


def test_mismatches_are_refused_with_a_clear_message(tmp_path, tiny_policy):
    save_policy(tiny_policy("rgb_only"), tmp_path)
    other = make_policy(tiny_config(d_v=8), variant="rgb_only")
    with pytest.raises(CheckpointMismatchError, match="d_v: checkpoint 16 vs policy 8"):
        load_weights(other, tmp_path)
    # weights that do not fit the stored config
    state = load_file(tmp_path / "model.safetensors")
    key = next(k for k in state if k.endswith("action_pos"))
    state[key] = torch.zeros(1, 1)
    state["extra.weight"] = torch.zeros(1)
    save_file(state, tmp_path / "model.safetensors")
    with pytest.raises(CheckpointMismatchError, match="unexpected \\(1\\): extra.weight; shape mismatch"):
        load_policy(tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    meta["format"] = "something/else"
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format"):
        load_policy(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nowhere")
