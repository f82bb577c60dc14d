"""A readout policy's own rollouts recorded on the oracle env: DAgger's states for ``--pose-demos``."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.demos import DemoStore
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.training.rollouts import record_rollouts


def _actor(**overrides):
    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=("cam_high", "cam_right_wrist"), state_dim=14, action_dim=14,
                      processor={"relative_action_dims": ()}, initial_noise="zeros", **overrides)
    return make_policy(cfg).eval()


def test_rollouts_keep_images_true_poses_and_failures_and_resume(tmp_path):
    actor = _actor(object_pose_dim=13)
    out = tmp_path / "rollouts"
    report = record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3000, 3001], ensemble_decay=0.01,
                             max_episode_steps=3, policy_name="tiny")
    assert (report.episodes, report.added, report.successes) == (2, 2, 0)  # an untrained policy fails: kept
    store = DemoStore(out)
    assert [e.seed for e in store.episodes] == [3000, 3001] and not any(e.success for e in store.episodes)
    assert store.num_frames == 6
    frames = store.frames
    state = frames[keys.STATE]
    assert state.shape == (6, 27)  # the joint state, then the oracle env's true poses
    cube = state[:, 14:17]
    assert bool((cube[:, 2] > 0).all())  # the cube's true height, not zeros
    assert frames[keys.image_key("cam_high")].shape == (6, 3, 28, 28)
    again = record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3000, 3001, 3002], ensemble_decay=0.01,
                            max_episode_steps=3, policy_name="tiny")
    assert (again.episodes, again.added) == (3, 1)  # the seeds in the store are skipped
    with pytest.raises(ConfigError, match="holds rollouts recorded with"):
        record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3003], ensemble_decay=0.05, max_episode_steps=3,
                        policy_name="tiny")


def test_a_policy_without_a_readout_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="needs a policy with an object-pose readout"):
        record_rollouts(_actor(), "aloha/transfer_cube", tmp_path / "r", seeds=[0])


def test_chunks_replanned_without_ensembling_are_carried_from_step_to_step(tmp_path):
    """Without ensembling the replanning wrapper's cached chunk must survive between the steps."""
    actor = _actor(object_pose_dim=13)
    report = record_rollouts(actor, "aloha/transfer_cube", tmp_path / "r", seeds=[0], replan_every=2,
                             max_episode_steps=5)
    assert report.episodes == 1 and DemoStore(tmp_path / "r").num_frames == 5
    manifest = DemoStore(tmp_path / "r").manifest["collection"]["rollouts"]
    assert (manifest["ensemble_decay"], manifest["replan_every"]) == (None, 2)  # the settings in effect


def test_a_store_of_expert_demonstrations_is_not_appended_to(tmp_path):
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "demos", lengths=(3,))
    with pytest.raises(ConfigError, match="is not a rollout store"):
        record_rollouts(_actor(object_pose_dim=13), "aloha/transfer_cube", root, seeds=[0], max_episode_steps=2)


def test_a_maniskill_readout_policys_rollouts_hold_the_true_cube_and_target(tmp_path):
    """PushCube-v1 (sapien_cpu): the perception-then-control policy of the ManiSkill rung (a keypoint readout,
    a head without images) rolls out on the oracle env; each frame keeps the 16 robot entries, then the
    cube's and the target's true positions (the readout's DAgger labels)."""
    pytest.importorskip("mani_skill")
    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=("base_camera",), image_size=(32, 32), state_dim=16,
                      action_dim=7, processor={"relative_action_dims": ()}, initial_noise="zeros",
                      object_pose_dim=5, pose_readout="keypoints", head_reads_images=False, gep={"num_views": 1})
    actor = make_policy(cfg).eval()
    report = record_rollouts(actor, "maniskill/PushCube-v1", tmp_path / "rollouts", seeds=[3000], ensemble_decay=0.01,
                             max_episode_steps=3, policy_name="tiny")
    assert (report.episodes, report.successes) == (1, 0)
    frames = DemoStore(tmp_path / "rollouts").frames
    state = frames[keys.STATE]  # [3, 16 + 5]
    assert state.shape == (3, 21) and frames[keys.image_key("base_camera")].shape == (3, 3, 32, 32)
    cube, goal = state[:, 16:19], state[:, 19:]
    assert bool((cube[:, 2] > 0.015).all()) and bool((cube[:, :2].abs() <= 0.1 + 1e-4).all())  # on the table
    torch.testing.assert_close(goal[:, 1], cube[:, 1], atol=1e-4, rtol=0)  # PushCube: the target beside the cube
    assert bool((goal[:, 0] - cube[:, 0] > 0.1).all())


def test_a_zoomed_policys_rollouts_record_its_zoom(tmp_path):
    """The frames' zoom is the policy's; the store says so, and training on it checks it (behavior_cloning)."""
    actor = _actor(object_pose_dim=13, camera_zoom={"cam_high": 2.0})
    record_rollouts(actor, "aloha/transfer_cube", tmp_path / "r", seeds=[0], max_episode_steps=2)
    assert DemoStore(tmp_path / "r").manifest["collection"]["rollouts"]["camera_zoom"] == {"cam_high": 2.0}
    record_rollouts(_actor(object_pose_dim=13), "aloha/transfer_cube", tmp_path / "plain", seeds=[0], max_episode_steps=2)
    assert "camera_zoom" not in DemoStore(tmp_path / "plain").manifest["collection"]["rollouts"]  # as before


def test_a_store_pinned_to_weights_resumes_under_another_name_and_refuses_other_weights(tmp_path):
    """A copied or moved run directory keeps its stores: with the weights' digest pinned, the policy's name is
    provenance only; other weights are refused under any name."""
    actor = _actor(object_pose_dim=13)
    out = tmp_path / "rollouts"
    record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3000], ensemble_decay=0.01, max_episode_steps=2,
                    policy_name="/runs/a/composed_0", policy_digest="d1")
    again = record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3000, 3001], ensemble_decay=0.01,
                            max_episode_steps=2, policy_name="/runs/b/composed_0", policy_digest="d1")
    assert (again.episodes, again.added) == (2, 1)
    assert DemoStore(out).manifest["collection"]["rollouts"]["policy"] == "/runs/a/composed_0"  # the first recorder
    with pytest.raises(ConfigError, match="holds rollouts recorded with"):
        record_rollouts(actor, "aloha/transfer_cube", out, seeds=[3002], ensemble_decay=0.01, max_episode_steps=2,
                        policy_name="/runs/a/composed_0", policy_digest="d2")
    unpinned = tmp_path / "unpinned"  # without a digest the name is all there is to tell policies apart
    record_rollouts(actor, "aloha/transfer_cube", unpinned, seeds=[0], ensemble_decay=0.01, max_episode_steps=2,
                    policy_name="a")
    with pytest.raises(ConfigError, match="holds rollouts recorded with"):
        record_rollouts(actor, "aloha/transfer_cube", unpinned, seeds=[1], ensemble_decay=0.01, max_episode_steps=2,
                        policy_name="b")


def test_a_store_left_without_episodes_takes_the_next_recorders_settings(tmp_path):
    """A first run that stopped before its first episode ended leaves its settings and no episode: the next
    recorder (another policy) is not refused, and the store names it, not the run that recorded nothing."""
    from geoalign_rl.demos import DemoWriter

    out = tmp_path / "rollouts"
    with DemoWriter(out, metadata={"rollouts": {"policy": "dead", "weights": "d0"}}):
        pass
    record_rollouts(_actor(object_pose_dim=13), "aloha/transfer_cube", out, seeds=[0], ensemble_decay=0.01,
                    max_episode_steps=2, policy_name="alive", policy_digest="d1")
    recorded = DemoStore(out).manifest["collection"]["rollouts"]
    assert (recorded["policy"], recorded["weights"]) == ("alive", "d1")
