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


def test_check_env_compares_the_camera_zoom():
    zoomed = tiny_config(camera_zoom={"cam_a": 2})
    assert zoomed.camera_zoom == {"cam_a": 2.0} and GeoAlignConfig.from_dict(zoomed.to_dict()) == zoomed
    with pytest.raises(ConfigError, match=r"camera zoom: env \{\} vs config.camera_zoom \{'cam_a': 2.0\}"):
        zoomed.check_env(MultiCamToyEnv())
    env = MultiCamToyEnv()
    env.camera_zoom = {"cam_a": 2.0}
    zoomed.check_env(env)
    with pytest.raises(ConfigError, match="camera zoom: env"):
        tiny_config().check_env(env)
    with pytest.raises(ConfigError, match="camera_zoom"):
        tiny_config(camera_zoom={"cam_z": 2.0})


def test_tiny_is_a_preset_and_tiny_config_is_it():
    from geoalign_rl.policy.config import TINY_COMPONENTS

    tiny = GeoAlignConfig.from_preset("tiny")
    assert tiny_config() == tiny
    # what tiny_config built before the preset existed: the cpu preset with the tiny sizes and a toy interface
    before = GeoAlignConfig.from_preset("cpu", camera_names=("cam_a", "cam_b"), image_size=(28, 28), state_dim=5,
                                        action_dim=3, horizon=4, replan_every=2, **TINY_COMPONENTS,
                                        processor={"relative_action_dims": (0, 1)})
    assert tiny == before
    merged = tiny_config(head={"state_dropout": 0.5}, processor={"normalization": "none"})
    assert (merged.head.state_dropout, merged.head.width, merged.head.depth) == (0.5, 16, 2)  # merged into tiny's head
    assert merged.processor.relative_action_dims == (0, 1) and merged.processor.normalization == "none"
    assert GeoAlignConfig.from_preset("tiny", head={"width": 32}).head.width == 32  # a preset's field can be overridden


def test_presets_are_named_alike_across_the_configs_a_run_resolves():
    """`geoalign train --preset NAME` and the ablation resolve NAME in each config's own PRESETS."""
    from geoalign_rl.geometry.train import PostTrainConfig
    from geoalign_rl.training.config import TrainConfig

    assert set(GeoAlignConfig.PRESETS) == set(TrainConfig.PRESETS) == set(PostTrainConfig.PRESETS) == {"paper", "cpu", "tiny"}
    assert set(GeoAlignConfig.COMPONENT_PRESETS) == set(GeoAlignConfig.PRESETS)


def test_the_policy_config_holds_no_optimizer_settings():
    fields = set(GeoAlignConfig.from_preset("cpu").to_dict())
    assert not fields & {"lr", "weight_decay", "gep_lr"}
    with pytest.raises(TypeError):
        GeoAlignConfig(lr=1e-4)


def test_configs_saved_with_the_retired_optimizer_fields_load():
    cfg = tiny_config(variant="unfrozen_encoder")
    old = {**cfg.to_dict(), "lr": 1e-4, "weight_decay": 1e-5, "gep_lr": 5e-6}  # a config.json of the code before
    assert GeoAlignConfig.from_dict(old) == cfg
    assert set(GeoAlignConfig.RETIRED_FIELDS) == {"lr", "weight_decay", "gep_lr"}
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['learning_rate'\]"):
        GeoAlignConfig.from_dict({**cfg.to_dict(), "learning_rate": 1e-4})  # anything else is still refused


def test_a_checkpoint_saved_with_the_retired_fields_loads(tmp_path):
    import json

    from geoalign_rl.policy.checkpoint import load_policy, load_weights, read_config, save_policy

    actor = make_policy(tiny_config(), variant="rgb_only")
    ckpt = save_policy(actor, tmp_path / "policy")
    meta = json.loads((ckpt / "config.json").read_text())
    meta["config"].update(lr=1e-4, weight_decay=1e-5, gep_lr=5e-6)  # as the code before wrote it
    (ckpt / "config.json").write_text(json.dumps(meta))
    assert read_config(ckpt) == actor.config
    again = load_policy(ckpt)
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in actor.state_dict().items())
    load_weights(make_policy(actor.config), ckpt)  # the configs compare equal


def test_an_object_pose_readout_excludes_the_oracle_state_and_the_state_dropout():
    assert GeoAlignConfig.from_preset("tiny", variant="rgb_only", object_pose_dim=13).object_pose_dim == 13
    with pytest.raises(ConfigError, match="object_pose_dim=-1 is invalid"):
        GeoAlignConfig.from_preset("tiny", object_pose_dim=-1)
    with pytest.raises(ConfigError, match="oracle_state=True"):
        GeoAlignConfig.from_preset("tiny", object_pose_dim=13, oracle_state=True)
    with pytest.raises(ConfigError, match="head.state_dropout=0.8"):
        GeoAlignConfig.from_preset("tiny", object_pose_dim=13, head={"state_dropout": 0.8})


def test_pose_readout_names_a_known_readout_and_needs_one():
    cfg = GeoAlignConfig.from_preset("tiny", variant="rgb_only", object_pose_dim=13, pose_readout="keypoints")
    assert cfg.pose_readout == "keypoints" and GeoAlignConfig.from_preset("tiny").pose_readout == "tokens"
    with pytest.raises(ConfigError, match="pose_readout='pixels' is invalid"):
        GeoAlignConfig.from_preset("tiny", object_pose_dim=13, pose_readout="pixels")
    with pytest.raises(ConfigError, match="pose_readout='keypoints' is invalid.*object_pose_dim=0"):
        GeoAlignConfig.from_preset("tiny", pose_readout="keypoints")


def test_a_head_without_images_needs_a_keypoint_readout_and_rgb_only():
    cfg = GeoAlignConfig.from_preset("tiny", variant="rgb_only", object_pose_dim=13, pose_readout="keypoints",
                                     head_reads_images=False)
    assert not cfg.head_reads_images and GeoAlignConfig.from_preset("tiny").head_reads_images
    for bad in ({}, {"object_pose_dim": 13}, {"object_pose_dim": 13, "pose_readout": "keypoints", "variant": "geoalign"}):
        with pytest.raises(ConfigError, match="head_reads_images=False is invalid.*keypoint object-pose readout"):
            GeoAlignConfig.from_preset("tiny", **{"variant": "rgb_only", **bad}, head_reads_images=False)
    with pytest.raises(ConfigError, match="head_reads_images=0 is invalid: expected True or False"):
        GeoAlignConfig.from_preset("tiny", head_reads_images=0)
    assert GeoAlignConfig.upgraded({"horizon": 16})["head_reads_images"] is True  # older runs: the head read images
