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
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.checkpoint import (CheckpointMismatchError, load_policy, load_weights, read_demo_seeds,
                                           save_policy, seed_ranges)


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


def test_demonstration_seeds_are_stored_as_ranges_and_read_back(tmp_path):
    actor = make_policy(tiny_config(), variant="rgb_only")
    seeds = {"aloha/plate_top": set(range(0, 1064)) - {3, 500}, "maniskill/PushCube-v1": {2}}
    save_policy(actor, tmp_path / "a", demo_seeds=seeds)
    meta = json.loads((tmp_path / "a" / "config.json").read_text())
    assert meta["demo_seeds"]["aloha/plate_top"] == [[0, 2], [4, 499], [501, 1063]]
    assert read_demo_seeds(tmp_path / "a") == seeds
    assert read_demo_seeds(tmp_path / "a" / "model.safetensors") == seeds
    assert read_demo_seeds(save_policy(actor, tmp_path / "b")) is None  # none recorded (nor shipped)
    assert "demo_seeds" not in json.loads((tmp_path / "b" / "config.json").read_text())
    assert seed_ranges([]) == [] and seed_ranges([5, 5, 6]) == [(5, 6)]
    load_policy(tmp_path / "a")  # the record does not change what loads


@pytest.mark.parametrize("bad", [[[3, 1]], [[0]], "0-3", [[0, 1.5]]])
def test_a_malformed_demo_seeds_record_is_one_line_naming_it(tmp_path, bad):
    save_policy(make_policy(tiny_config(), variant="rgb_only"), tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    meta["demo_seeds"] = {"aloha/plate_top": bad}
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError) as info:
        read_demo_seeds(tmp_path)
    assert len(str(info.value).splitlines()) == 1 and "demo_seeds['aloha/plate_top']" in str(info.value)
