"""A policy checkpoint loads from anywhere: model.safetensors holds the GEP weights, so the
`--gep-checkpoint` file it was trained with (named in config.json, often by a relative path) need
not exist where or when it is loaded."""

from __future__ import annotations

import shutil

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys, make_policy
from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2, save_state_dict
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.checkpoint import load_policy, load_weights, save_policy


def _obs(cfg):
    g = torch.Generator().manual_seed(0)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in cfg.camera_names}, [2])
    td[keys.STATE] = torch.randn(2, cfg.state_dim, generator=g)
    td[keys.INSTRUCTION] = "stack"
    return td


def _chunk(actor, cfg):
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(_obs(cfg))[keys.ACTION_CHUNK]


@pytest.fixture
def trained_elsewhere(tmp_path, monkeypatch):
    """A geoalign policy built in `work/` with a relative GEP checkpoint path, saved to work/run/policy."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    torch.manual_seed(123)
    save_state_dict(load_depth_anything_v2(None), "gep/post_trained.pth")  # the GEP weights, as post-training writes them
    torch.manual_seed(0)  # the policy's own random init differs from the GEP file's
    actor = make_policy(tiny_config(gep_checkpoint="gep/post_trained.pth"), variant="geoalign")
    gep_file = torch.load("gep/post_trained.pth", weights_only=True)
    backbone = actor.stage("gep").encoder.backbone.state_dict()
    assert all(torch.equal(backbone[k], v) for k, v in gep_file.items())  # the actor really holds the file's weights
    save_policy(actor, "run/policy")
    return work, actor


def test_a_checkpoint_loads_after_its_gep_file_is_gone_and_from_another_folder(trained_elsewhere, tmp_path, monkeypatch):
    work, actor = trained_elsewhere
    expected = _chunk(actor, actor.config)
    (work / "gep" / "post_trained.pth").unlink()
    moved = shutil.copytree(work / "run" / "policy", tmp_path / "elsewhere" / "policy")
    shutil.rmtree(work)
    monkeypatch.chdir(tmp_path / "elsewhere")  # the relative path resolves nowhere now

    torch.manual_seed(999)  # a backbone left at its random init would give other actions
    again = load_policy(moved)
    torch.testing.assert_close(_chunk(again, again.config), expected)
    assert again.config.gep_checkpoint == "gep/post_trained.pth"  # kept, as provenance only
    assert again.config == actor.config


def test_weights_load_into_an_actor_built_with_another_gep_path(trained_elsewhere):
    """The GEP path is provenance: an actor built without it takes the checkpoint's weights."""
    work, actor = trained_elsewhere
    other = make_policy(tiny_config(), variant="geoalign")
    load_weights(other, work / "run" / "policy")
    torch.testing.assert_close(_chunk(other, other.config), _chunk(actor, actor.config))
