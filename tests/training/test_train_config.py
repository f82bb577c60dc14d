"""TrainConfig owns the optimizer settings; train_policy takes resolved configs; old runs still resume."""

from __future__ import annotations

import json

import pytest

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import TINY_COMPONENTS, make_policy, tiny_config
from geoalign_rl.policy.processor import ALOHA_RELATIVE_DIMS
from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy
from geoalign_rl.training.config import TrainConfig


def test_optimizer_groups_take_their_rates_from_the_train_config():
    cfg = TrainConfig.from_preset("cpu", weight_decay=0.01)
    actor = make_policy(tiny_config(), variant="unfrozen_encoder")
    groups = {g["name"]: g for g in cfg.optimizer_groups(actor.parameter_groups())}
    assert groups[keys.POLICY_PARAMS]["lr"] == cfg.lr == 3e-4
    # the formula train_policy used before: lr * (encoder_lr_scale for the backbone, else 1)
    assert groups[keys.GEP_BACKBONE_PARAMS]["lr"] == cfg.lr * cfg.encoder_lr_scale
    assert {g["weight_decay"] for g in groups.values()} == {0.01}
    assert [g["params"] for g in groups.values()] == [g["params"] for g in actor.parameter_groups()]


def test_a_keypoint_readout_learns_in_its_own_group_at_pose_readout_lr_scale():
    cfg = TrainConfig.from_preset("cpu", pose_readout_lr_scale=10.0)
    kp = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5, pose_readout="keypoints"))
    groups = {g["name"]: g for g in cfg.optimizer_groups(kp.parameter_groups())}
    assert groups[keys.POSE_READOUT_PARAMS]["lr"] == pytest.approx(10 * cfg.lr) and groups[keys.POLICY_PARAMS]["lr"] == cfg.lr
    readout = {id(p) for p in kp.stage("pose").readout.parameters()}
    assert {id(p) for p in groups[keys.POSE_READOUT_PARAMS]["params"]} == readout
    assert not readout & {id(p) for p in groups[keys.POLICY_PARAMS]["params"]}
    assert sum(len(g["params"]) for g in groups.values()) == len([p for p in kp.parameters() if p.requires_grad])
    tokens = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5))  # the token readout: one group, as before
    assert [g["name"] for g in tokens.parameter_groups()] == [keys.POLICY_PARAMS]


@pytest.mark.parametrize("field, value", [("weight_decay", -1.0), ("encoder_lr_scale", 0.0), ("lr", 0.0),
                                          ("pose_readout_lr_scale", 0.0), ("pose_mask_symmetric_yaw", 1),
                                          ("pose_keypoint_weight", -1.0)])
def test_bad_optimizer_settings_are_refused(field, value):
    with pytest.raises(ConfigError, match=rf"TrainConfig.{field}={value!r} is invalid"):
        TrainConfig.from_preset("tiny", **{field: value})


def _train():
    return TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1)


def test_train_policy_takes_a_resolved_policy_config(aloha_shaped_store, tmp_path):
    policy = policy_config_for_store(aloha_shaped_store, "tiny", "rgb_only")  # the store's path or a DemoStore
    assert (policy.camera_names, policy.state_dim, policy.horizon) == (("cam_high", "cam_right_wrist"), 14, 4)
    assert policy.processor.relative_action_dims == ALOHA_RELATIVE_DIMS  # the tiny preset's toy dims give way to ALOHA's
    run = tmp_path / "run"
    train_policy(aloha_shaped_store, run, policy_config=policy, train_config=_train(),
                 show_progress=False)
    assert json.loads((run / "run.json").read_text())["policy"] == policy.to_dict()
    with pytest.raises(TypeError, match="policy_config and also variant"):
        train_policy(aloha_shaped_store, run, policy_config=policy, train_config=_train(),
                     variant="geoalign")
    with pytest.raises(ConfigError, match=r"does not fit the demonstrations.*state dim: store 14 vs config.state_dim 5"):
        train_policy(aloha_shaped_store, tmp_path / "other", policy_config=tiny_config(camera_names=("cam_high",),
                     gep={"num_views": 1}), train_config=_train())


def test_the_shorthand_is_the_cpu_preset_fitted_to_the_store(aloha_shaped_store):
    from geoalign_rl.demos import DemoStore

    store = DemoStore(aloha_shaped_store)
    assert policy_config_for_store(store, variant="rgb_only", **TINY_COMPONENTS) == policy_config_for_store(
        store, "cpu", "rgb_only", **TINY_COMPONENTS)


def test_a_run_started_before_the_optimizer_fields_moved_resumes(aloha_shaped_store, tmp_path):
    run = tmp_path / "run"
    policy = policy_config_for_store(aloha_shaped_store, "tiny", "rgb_only")
    train_policy(aloha_shaped_store, run, policy_config=policy, train_config=_train(),
                 show_progress=False)
    pinned = json.loads((run / "run.json").read_text())
    pinned["policy"].update(lr=1e-4, weight_decay=1e-5, gep_lr=5e-6)  # what the code before pinned
    del pinned["policy"]["camera_zoom"]  # older code had no zoom (GeoAlignConfig.ADDED_FIELDS)
    del pinned["policy"]["oracle_tcp"]  # nor TCP entries
    del pinned["train"]["pose_readout_lr_scale"]  # nor this (TrainConfig.ADDED_FIELDS)
    del pinned["train"]["pose_mask_symmetric_yaw"]  # nor the symmetric-yaw mask
    (run / "run.json").write_text(json.dumps(pinned, indent=2))
    import torch

    (last,) = run.rglob("last.pt")  # the checkpoint's own TrainConfig, as older code wrote it
    state = torch.load(last, weights_only=True)
    state["config"] = json.dumps({k: v for k, v in json.loads(state["config"]).items()
                                  if k not in ("pose_readout_lr_scale", "pose_mask_symmetric_yaw")})
    torch.save(state, last)
    train_policy(aloha_shaped_store, run, policy_config=policy, train_config=_train(),
                 show_progress=False)  # resumes (nothing left to train) instead of refusing other settings
    assert json.loads((run / "run.json").read_text())["policy"] == policy.to_dict()
    with pytest.raises(ConfigError, match="other settings"):  # other settings are still refused
        train_policy(aloha_shaped_store, run, policy_config=policy.replace(horizon=3),
                     train_config=_train(), show_progress=False)


def test_a_policy_config_without_the_stores_camera_zoom_is_refused(tmp_path):
    from geoalign_rl.demos import DemoWriter
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "zoomed")
    with DemoWriter(root, metadata={"collect": {"camera_zoom": {"cam_high": 2.0}}}):
        pass
    policy = policy_config_for_store(root, "tiny", "rgb_only")
    assert policy.camera_zoom == {"cam_high": 2.0}
    with pytest.raises(ConfigError, match=r"camera zoom: store \{'cam_high': 2.0\} vs config.camera_zoom \{\}"):
        train_policy(root, tmp_path / "run", policy_config=policy.replace(camera_zoom={}), train_config=_train(),
                     show_progress=False)
