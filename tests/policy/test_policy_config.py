"""GeoAlignConfig: presets, variants, environment checks, the paper preset's size."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl import GeoAlignConfig, make_policy
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import tiny_config
from toy_env import MultiCamToyEnv


def test_presets_compose_component_presets():
    cpu, paper = GeoAlignConfig.from_preset("cpu"), GeoAlignConfig.from_preset("paper")
    assert cpu.gep.image_size % 14 == 0 and len(cpu.camera_names) == 2 and cpu.head.depth <= 4
    assert paper.gep.image_size == 518 and paper.d_v == 2048 and paper.head.depth == 32
    assert paper.aligner.num_queries == 8 and paper.aligner.num_heads == 8 and paper.horizon == 16
    assert paper.head.num_inference_steps == 4 and paper.head.state_dropout == 0.8
    assert GeoAlignConfig.from_dict(paper.to_dict()) == paper
    assert GeoAlignConfig.from_preset("cpu", head={"depth": 3}).head.depth == 3


def test_paper_preset_builds_on_meta_and_reports_its_size():
    with torch.device("meta"):
        actor = make_policy("paper")
    counts = actor.parameter_counts()
    assert counts["total"] == sum(p.numel() for p in actor.parameters())
    assert 1.0e9 < counts["total"] < 1.5e9 and counts["head"] > 1.0e9  # 32-layer DiT at width 1536 dominates
    assert counts["total"] - counts["trainable"] == sum(p.numel() for p in actor.stage("gep").encoder.backbone.parameters())
    assert all(p.is_meta for p in actor.parameters())


def test_variants_pick_gep_weights_and_freezing():
    cfg = tiny_config(gep_checkpoint="post.safetensors", gep_base_checkpoint="base.safetensors")
    assert cfg.resolved_gep("geoalign").checkpoint == "post.safetensors"
    assert cfg.resolved_gep("no_post_training").checkpoint == "base.safetensors"
    assert cfg.resolved_gep("geoalign").frozen and not cfg.resolved_gep("unfrozen_encoder").frozen
    with pytest.raises(ConfigError, match="gep_base_checkpoint"):
        tiny_config(gep_checkpoint="post.safetensors").resolved_gep("no_post_training")
    with pytest.raises(ConfigError, match="gep_checkpoint"):
        tiny_config(gep={"checkpoint": "x"})
    with pytest.raises(ConfigError, match="gep.num_views"):
        tiny_config(camera_names=("a", "b", "c"))
    with pytest.raises(ConfigError, match="replan_every"):
        tiny_config(replan_every=9)


def test_check_env_names_both_sides():
    cfg = tiny_config()
    cfg.check_env(MultiCamToyEnv())
    with pytest.raises(ConfigError, match=r"cameras: env \('x', 'y'\) vs config.camera_names \('cam_a', 'cam_b'\)"):
        cfg.check_env(MultiCamToyEnv(camera_names=("x", "y")))
    with pytest.raises(ConfigError, match="state dim: env 7.*vs config.state_dim 5"):
        cfg.check_env(MultiCamToyEnv(state_dim=7))
    with pytest.raises(ConfigError, match="action dim: env 2 vs config.action_dim 3"):
        cfg.check_env(MultiCamToyEnv(action_dim=2))
    with pytest.raises(ConfigError, match="has no attribute 'camera_names'"):
        cfg.check_env(object())
