"""`geoalign train` + `geoalign eval` end to end on a tiny store: two variants, resume, nothing twice."""

from __future__ import annotations

import json

import pytest
import torch

from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import TINY_COMPONENTS
from geoalign_rl.training.behavior_cloning import train_policy
from geoalign_rl.training.config import TrainConfig

CAMERAS = ("cam_high", "cam_right_wrist")
TINY = TINY_COMPONENTS  # the tiny test policy's component sizes


@pytest.fixture(scope="module")
def store(aloha_shaped_store):
    """Three short ALOHA-shaped episodes (14-D state and action, two 28x28 cameras)."""
    return aloha_shaped_store


def config(steps):
    return TrainConfig.from_preset("tiny", steps=steps, ckpt_every=2, log_every=1)


@pytest.mark.parametrize("variant", ["rgb_only", "geoalign"])
def test_train_resume_and_evaluate(store, tmp_path, variant, capsys):
    from geoalign_rl.cli import main
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy, read_demo_seeds

    run = tmp_path / "run"
    policy_dir = train_policy(store, run, variant=variant, train_config=config(4), show_progress=False, **TINY)
    actor = load_policy(policy_dir)
    assert actor.config.variant == variant and actor.config.camera_names == CAMERAS
    assert actor.processor.fitted
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert state["step"] == 4

    # Rerunning the finished run resumes it: no step is trained twice, the weights stay the same.
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    train_policy(store, run, variant=variant, train_config=config(4), show_progress=False, **TINY)
    after = load_policy(policy_dir).state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(ConfigError, match="other settings"):
        train_policy(store, run, variant=variant, train_config=config(5), show_progress=False, **TINY)

    # The policy records its demonstrations' seeds, and evaluation refuses them: not a held-out score.
    out = tmp_path / "eval"
    argv = ["eval", "--ckpt", str(policy_dir), "--task", "aloha/plate_top", "--episodes", "2",
            "--max-steps", "3", "--out", str(out)]
    assert read_demo_seeds(policy_dir) == {"aloha/plate_top": {e.seed for e in DemoStore(store).episodes}}
    assert main(argv + ["--seed", "1"]) == 2
    assert "seeds of the policy's demonstrations" in capsys.readouterr().err and not out.exists()
    # Evaluate 2 held-out episodes in a collector, then again: the log keeps each episode once.
    argv += ["--seed", "10"]
    assert main(argv) == 0
    assert main(argv) == 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert sorted(r["seed"] for r in records) == [10, 11]
    assert all(r["variant"] == variant and r["steps"] == 3 for r in records)
    assert f"| {variant} |" in (out / "results.md").read_text()


def test_policy_config_follows_the_store(tmp_path, aloha_shaped_store):
    """One camera and delta (ManiSkill) actions: one GEP view, no relative action dims; ALOHA keeps its joints."""
    import torch
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.demos import DemoStore, DemoWriter
    from geoalign_rl.training.behavior_cloning import policy_config_for_store

    T = 5
    with DemoWriter(tmp_path / "ms") as writer:
        frames = {keys.STATE: torch.zeros(T, 9), keys.ACTION: torch.zeros(T, 7),
                  keys.image_key("base_camera"): torch.zeros(T, 3, 28, 28, dtype=torch.uint8),
                  ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}
        writer.add_episode(TensorDict(frames, [T]), task="maniskill/PushCube-v1", seed=0, success=True,
                           instruction="push the cube")
    cfg = policy_config_for_store(DemoStore(tmp_path / "ms"), "cpu", "rgb_only")
    assert (cfg.camera_names, cfg.gep.num_views, cfg.processor.relative_action_dims) == (("base_camera",), 1, ())
    assert (cfg.state_dim, cfg.action_dim) == (9, 7)
    aloha = policy_config_for_store(DemoStore(aloha_shaped_store), "cpu", "geoalign")
    assert aloha.gep.num_views == 2 and len(aloha.processor.relative_action_dims) == 12
    assert aloha.camera_zoom == {}


def test_a_store_of_zoomed_cameras_makes_a_policy_evaluated_with_that_zoom(tmp_path):
    from geoalign_rl.demos import DemoStore, DemoWriter
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "zoomed")
    assert policy_config_for_store(DemoStore(root), "cpu", "rgb_only").camera_zoom == {}  # none recorded, none assumed
    with DemoWriter(root, metadata={"collect": {"camera_zoom": {"cam_high": 2.0, "cam_left_wrist": 3.0}}}):
        pass
    cfg = policy_config_for_store(DemoStore(root), "cpu", "rgb_only")
    assert cfg.camera_zoom == {"cam_high": 2.0}  # only the policy's cameras
    assert cfg.env_options()["camera_zoom"] == {"cam_high": 2.0}
    assert "camera_zoom" not in cfg.replace(camera_zoom={}).env_options()


def test_held_out_episodes_are_not_trained_on_and_their_action_error_is_logged(store, tmp_path):
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.training.behavior_cloning import split_episodes

    train, held = split_episodes(DemoStore(store), 1)
    assert len(held) == 1 and held[0] not in train
    cfg = TrainConfig.from_preset("tiny", steps=4, ckpt_every=2, log_every=1, val_episodes=1, val_every=2)
    train_policy(store, tmp_path / "run", variant="rgb_only", train_config=cfg, show_progress=False, **TINY)
    rows = [line.split(",") for line in (tmp_path / "run" / "scalars" / "val_action_error.csv").read_text().split()]
    assert [int(float(r[0])) for r in rows] == [2, 4]
    assert all(float(r[1]) > 0 for r in rows)  # a random-ish policy is off the demonstrations
    with pytest.raises(ConfigError, match="val_episodes=3"):
        split_episodes(DemoStore(store), 3)  # every task keeps a training episode


def test_a_runs_checkpoint_exports_the_policy_it_ends_with(store, tmp_path):
    """`geoalign policy export RUN`: the last checkpoint's moving average; for a finished run, its policy/."""
    from geoalign_rl.cli import main
    from geoalign_rl.policy.checkpoint import load_policy, read_demo_seeds

    cfg = TrainConfig.from_preset("tiny", steps=4, ckpt_every=2, log_every=1, ema_decay=0.9)
    policy_dir = train_policy(store, tmp_path / "run", variant="rgb_only", train_config=cfg, show_progress=False, **TINY)
    assert main(["policy", "export", str(tmp_path / "run"), "--out", str(tmp_path / "exported")]) == 0
    final, exported = load_policy(policy_dir).state_dict(), load_policy(tmp_path / "exported").state_dict()
    assert final.keys() == exported.keys() and all(torch.equal(final[k], exported[k]) for k in final)
    assert read_demo_seeds(tmp_path / "exported") == read_demo_seeds(policy_dir) != {}  # evaluation still refuses them
    with pytest.raises(SystemExit, match="does not exist"):
        main(["policy", "export", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="own policy/ folder"):
        main(["policy", "export", str(tmp_path / "run"), "--out", str(policy_dir)])


def test_an_object_pose_readout_trains_on_the_oracle_entries_and_evaluates_without_them(tmp_path):
    """A store collected with --oracle and cameras: the policy reads the 14-D state, predicts the oracle
    entries from its images (loss_pose, the held-out position error logged) and runs on an env that
    serves no oracle entry."""
    from geoalign_rl.cli import main
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=13)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True)
    assert (cfg.state_dim, cfg.object_pose_dim, cfg.oracle_state) == (14, 13, False)
    assert "oracle" not in cfg.env_options()
    assert policy_config_for_store(DemoStore(root), "tiny", "rgb_only").oracle_state  # without it: an oracle policy
    with pytest.raises(ConfigError, match="collected with cameras and --oracle"):
        policy_config_for_store(DemoStore(write_aloha_shaped_store(tmp_path / "plain")), "tiny", "rgb_only",
                                object_pose_readout=True)
    # ManiSkill: the robot's 16 entries (joints, TCP pose) stay the state, the env's oracle layout is predicted
    pushcube = write_aloha_shaped_store(tmp_path / "pushcube", cameras=("base_camera",), task="maniskill/PushCube-v1",
                                        state_dim=16, action_dim=7, oracle_dims=5)
    ms = policy_config_for_store(DemoStore(pushcube), "tiny", "rgb_only", object_pose_readout=True)
    assert (ms.state_dim, ms.object_pose_dim, ms.action_dim, ms.oracle_state) == (16, 5, 7, False)
    # --oracle-tcp: an oracle policy whose env serves the TCP entries too; its TCP entries are no object pose
    tcp = write_aloha_shaped_store(tmp_path / "tcp", cameras=(), oracle_dims=19, oracle_tcp=True)
    tcp_cfg = policy_config_for_store(DemoStore(tcp), "tiny", "rgb_only")
    assert tcp_cfg.oracle_tcp and tcp_cfg.env_options()["oracle_tcp"] and tcp_cfg.state_dim == 33
    with pytest.raises(ConfigError, match="oracle_tcp=True"):
        policy_config_for_store(DemoStore(write_aloha_shaped_store(tmp_path / "tcp_cams", oracle_dims=19, oracle_tcp=True)),
                                "tiny", "rgb_only", object_pose_readout=True)
    libero = write_aloha_shaped_store(tmp_path / "libero", cameras=("agentview",), task="libero_goal/open_the_top_drawer",
                                      oracle_dims=5)
    with pytest.raises(ConfigError, match="has no oracle observation"):
        policy_config_for_store(DemoStore(libero), "tiny", "rgb_only", object_pose_readout=True)

    train = TrainConfig.from_preset("tiny", steps=4, ckpt_every=2, log_every=1, val_episodes=1, val_every=2)
    policy_dir = train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train, show_progress=False)
    metrics = tmp_path / "run" / "scalars"
    assert (metrics / "loss_pose.csv").is_file() and (metrics / "loss_flow.csv").is_file()
    rows = [line.split(",") for line in (metrics / "val_object_position_error_cm.csv").read_text().split()]
    assert [int(float(r[0])) for r in rows] == [2, 4] and all(float(r[1]) > 0 for r in rows)
    assert not list(metrics.glob("val_position_error_cm_*"))  # 13 entries are not plate_top's layout: no names
    actor = load_policy(policy_dir)
    assert actor.config.object_pose_dim == 13 and "pose" in actor.module.keys()
    readout = actor.stage("pose").readout
    assert not torch.equal(readout.std, torch.ones(13))  # fitted on the training episodes' oracle entries

    out = tmp_path / "eval"
    assert main(["eval", "--ckpt", str(policy_dir), "--task", "aloha/plate_top", "--episodes", "1", "--seed", "10",
                 "--max-steps", "3", "--out", str(out)]) == 0
    assert "| rgb_only |" in (out / "results.md").read_text()


def test_readout_training_logs_each_objects_error(tmp_path):
    """With the task's oracle layout (plate_top: the plate's x y z, then the block's 13 entries) each object's
    held-out position error is logged by name; the first one is the plate's, as the older metric."""
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.envs.aloha import pose_bodies
    from geoalign_rl.training.behavior_cloning import oracle_pose_layout, policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=16)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True)
    layout, orders = oracle_pose_layout(DemoStore(root), cfg)
    assert pose_bodies(layout) == {"plate": 0, "block": 3} and orders == {"oracle/block/joint": 4}
    train = TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1, val_episodes=1, val_every=2)
    train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train, show_progress=False)
    metrics = tmp_path / "run" / "scalars"
    plate, block, first = ([float(v) for v in (metrics / f"{name}.csv").read_text().split()[-1].split(",")]
                           for name in ("val_position_error_cm_plate", "val_position_error_cm_block",
                                        "val_object_position_error_cm"))
    assert plate == first and block[0] == 2 and block[1] > 0 and block != plate


def test_the_symmetric_yaw_mask_leaves_the_blocks_unobservable_entries_out(tmp_path):
    """--pose-mask-symmetric-yaw on plate_top: the block's quaternion and cos/sin of 1 and 2 yaw (entries 6-13
    after the plate's x y z and the block's x y z) leave the readout's loss; refused where there is nothing
    to mask, in one line, before a run is pinned."""
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.symmetric_yaw import SymmetricYaw
    from geoalign_rl.training.behavior_cloning import oracle_pose_layout, policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=16)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True)
    assert SymmetricYaw(*oracle_pose_layout(DemoStore(root), cfg)).unobservable() == list(range(6, 14))
    train = TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1)
    losses = []
    for name, mask in (("plain", False), ("masked", True)):
        train_policy(root, tmp_path / name, policy_config=cfg, train_config=train.replace(pose_mask_symmetric_yaw=mask),
                     show_progress=False)
        losses.append((tmp_path / name / "scalars" / "loss_pose.csv").read_text().split()[0])
    assert losses[0] != losses[1]  # the same first batch, another loss
    cube = write_aloha_shaped_store(tmp_path / "cube", task="aloha/transfer_cube", oracle_dims=13)
    short = write_aloha_shaped_store(tmp_path / "short", oracle_dims=13)  # not plate_top's 16 entries
    readout = dict(object_pose_readout=True)
    for store, overrides, match in ((cube, readout, "aloha/transfer_cube: it has no body seen modulo a turn"),
                                    (short, readout, "has 16 pose entries, the readout 13"),
                                    (root, {}, "the policy has no object-pose readout")):
        config = policy_config_for_store(DemoStore(store), "tiny", "rgb_only", **overrides)
        with pytest.raises(ConfigError, match=r"pose_mask_symmetric_yaw=True \(--pose-mask-symmetric-yaw\) is invalid.*" + match):
            train_policy(store, tmp_path / "refused", policy_config=config,
                         train_config=train.replace(pose_mask_symmetric_yaw=True), show_progress=False)
    assert not (tmp_path / "refused" / "run.json").exists()


def test_keypoint_supervision_trains_on_the_stores_calibration(tmp_path):
    """--pose-keypoint-weight: the batches carry each camera's calibration and loss_keypoints is logged;
    refused in one line for a token readout or a store without calibration, before a run is pinned."""
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=16, calibration=True)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True, pose_readout="keypoints")
    train = TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1, pose_keypoint_weight=0.5)
    train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train, show_progress=False)
    assert float((tmp_path / "run" / "scalars" / "loss_keypoints.csv").read_text().split()[0].split(",")[1]) > 0
    train_policy(root, tmp_path / "off", policy_config=cfg, train_config=train.replace(pose_keypoint_weight=0.0),
                 show_progress=False)
    from geoalign_rl.policy.checkpoint import load_policy

    trunk = [load_policy(tmp_path / r / "policy").stage("pose").readout.trunk[0].weight for r in ("run", "off")]
    assert not torch.equal(*trunk)  # the same seed and batches: the supervision moved the readout
    plain = write_aloha_shaped_store(tmp_path / "plain", oracle_dims=16)
    tokens = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True)
    for store, config, match in ((root, tokens, "expected a keypoint readout"), (plain, cfg, "has no camera calibration")):
        with pytest.raises(ConfigError, match=r"pose_keypoint_weight=0\.5 \(--pose-keypoint-weight\) is invalid.*" + match):
            train_policy(store, tmp_path / "refused", policy_config=config, train_config=train, show_progress=False)
    assert not (tmp_path / "refused" / "run.json").exists()


def _readout_setup(tmp_path):
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=13)
    rollouts = write_aloha_shaped_store(tmp_path / "rollouts", lengths=(7, 5), oracle_dims=13)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True)
    return root, rollouts, cfg


def test_readout_only_frames_train_the_readout_and_not_the_flow_head(tmp_path):
    """Rollout frames (DAgger's states) are all padding for the flow loss: their actions change nothing
    there, while their images still move the readout's loss."""
    from geoalign_rl import keys
    from geoalign_rl.demos import ActionChunkSampler, DemoStore
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.loss import FlowMatchingLoss
    from geoalign_rl.training.behavior_cloning import readout_only, split_object_pose

    root, rollouts, cfg = _readout_setup(tmp_path)
    torch.manual_seed(0)
    loss = FlowMatchingLoss(make_policy(cfg))
    obs = [keys.image_key(c) for c in cfg.camera_names] + [keys.STATE]
    demo = split_object_pose(ActionChunkSampler(DemoStore(root), cfg.horizon, obs_keys=obs, seed=0).sample(3), cfg)
    roll = readout_only(split_object_pose(ActionChunkSampler(DemoStore(rollouts), cfg.horizon, obs_keys=obs,
                                                             successful_only=False, seed=0).sample(2), cfg))
    assert roll[keys.ACTION_IS_PAD].all()

    def losses(extra):
        batch = loss.draw_sample_randomness(torch.cat([demo.clone(), extra]), torch.Generator().manual_seed(1))
        with torch.no_grad():
            return loss(batch)

    base = losses(roll.clone())
    other = roll.clone()
    other[keys.ACTION_CHUNK] = other[keys.ACTION_CHUNK] + 5.0  # what the learner executed: not a label
    assert torch.equal(losses(other)["loss_flow"], base["loss_flow"])
    other = roll.clone()
    other[keys.OBJECT_POSE] = other[keys.OBJECT_POSE] + 1.0  # the true poses are the label
    assert not torch.equal(losses(other)["loss_pose"], base["loss_pose"])


def test_training_mixes_a_rollout_store_into_each_batch(tmp_path):
    root, rollouts, cfg = _readout_setup(tmp_path)
    train = TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1)
    train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train, show_progress=False,
                 pose_demos=rollouts, pose_share=0.25)
    pinned = json.loads((tmp_path / "run" / "run.json").read_text())["pose_demos"]
    assert pinned == [{"store": str(rollouts.resolve()), "share": 0.25, "episodes": 2}]
    with pytest.raises(ConfigError, match="other settings"):  # the share is part of what a resume must match
        train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train, show_progress=False,
                     pose_demos=rollouts, pose_share=0.5)

    def refused(match, **kwargs):
        with pytest.raises(ConfigError, match=match):
            train_policy(root, tmp_path / "refused", policy_config=kwargs.pop("cfg", cfg), train_config=train,
                         show_progress=False, **kwargs)

    refused(r"pose_share=1\.0 is invalid: expected the share", pose_demos=rollouts, pose_share=1.0)
    refused(r"together below 1", pose_demos=[rollouts, rollouts], pose_share=[0.5, 0.5])
    refused(r"expected one share per rollout store", pose_demos=[rollouts, rollouts], pose_share=0.25)
    refused(r"leaves no demonstration in a batch of 4", pose_demos=[rollouts, rollouts], pose_share=[0.4, 0.4])
    refused(r"pose_share=0\.3 is invalid without pose_demos", pose_share=0.3)
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    oracle_policy = policy_config_for_store(root, "tiny", "rgb_only")
    refused("without an object-pose readout", cfg=oracle_policy, pose_demos=rollouts, pose_share=0.25)
    other = write_aloha_shaped_store(tmp_path / "other", lengths=(4,), oracle_dims=12)
    refused("does not match the demonstrations: observation/state", pose_demos=other, pose_share=0.25)
    zoomed = write_aloha_shaped_store(tmp_path / "zoomed", lengths=(4,), oracle_dims=13,  # a zoomed policy's rollouts
                                      metadata={"rollouts": {"camera_zoom": {"cam_high": 2.0}}})
    refused(r"rendered with camera zoom \{'cam_high': 2\.0\}, expected \{\}", pose_demos=zoomed, pose_share=0.25)
    zoomed_demos = write_aloha_shaped_store(tmp_path / "zoomed_demos", oracle_dims=13,  # demos collected zoomed
                                            metadata={"collect": {"oracle": True, "camera_zoom": {"cam_high": 2.0}}})
    from geoalign_rl.demos import DemoStore

    zoomed_cfg = policy_config_for_store(DemoStore(zoomed_demos), "tiny", "rgb_only", object_pose_readout=True)
    assert zoomed_cfg.camera_zoom == {"cam_high": 2.0}
    train_policy(zoomed_demos, tmp_path / "zoomed_run", policy_config=zoomed_cfg, train_config=train,
                 show_progress=False, pose_demos=zoomed, pose_share=0.25)  # the same zoom: accepted
    assert not (tmp_path / "refused" / "run.json").exists()


def test_init_from_starts_from_a_policys_weights(tmp_path):
    from geoalign_rl.policy.checkpoint import load_policy

    root, _, cfg = _readout_setup(tmp_path)
    first = train_policy(root, tmp_path / "a", policy_config=cfg, train_config=config(3), show_progress=False)
    still = TrainConfig.from_preset("tiny", steps=1, lr=1e-12, ckpt_every=2, log_every=1)
    again = train_policy(root, tmp_path / "b", policy_config=cfg, train_config=still, show_progress=False,
                         init_from=first)
    fresh = train_policy(root, tmp_path / "c", policy_config=cfg, train_config=still, show_progress=False)
    a, b, c = (load_policy(p).state_dict() for p in (first, again, fresh))
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)
    assert not all(torch.allclose(a[k].float(), c[k].float(), atol=1e-6) for k in a)
    with pytest.raises(ConfigError, match=r"init_from=.* differs from the run's in \[.*'variant'"):
        from geoalign_rl.training.behavior_cloning import policy_config_for_store

        train_policy(root, tmp_path / "d", policy_config=policy_config_for_store(root, "tiny", "geoalign",
                                                                                 object_pose_readout=True),
                     train_config=still, show_progress=False, init_from=first)


def test_init_from_may_swap_the_readout_and_keeps_every_other_weight(tmp_path):
    """A run with another pose_readout starts from the policy's weights everywhere but the pose stage,
    whose readout starts fresh with the source's pose normalization (its head's units); a readout learning
    rate without a keypoint readout is refused."""
    import dataclasses

    from geoalign_rl.policy.checkpoint import load_policy

    root, other, cfg = _readout_setup(tmp_path)
    first = train_policy(root, tmp_path / "a", policy_config=cfg, train_config=config(3), show_progress=False)
    still = TrainConfig.from_preset("tiny", steps=1, lr=1e-12, ckpt_every=2, log_every=1)
    swapped = train_policy(other, tmp_path / "b", policy_config=dataclasses.replace(cfg, pose_readout="keypoints"),
                           train_config=still, show_progress=False, init_from=first)  # another store's poses
    refit = train_policy(other, tmp_path / "r", policy_config=dataclasses.replace(cfg, pose_readout="keypoints"),
                         train_config=still, show_progress=False)
    a, b = load_policy(first), load_policy(swapped)
    assert b.config.pose_readout == "keypoints"
    wa, wb = a.state_dict(), b.state_dict()
    rest = [k for k in wa if not k.startswith("module.pose.")]
    assert rest and all(torch.allclose(wa[k].float(), wb[k].float(), atol=1e-6) for k in rest)
    readout_a, readout_b = a.stage("pose").readout, b.stage("pose").readout
    assert torch.allclose(readout_a.mean, readout_b.mean) and torch.allclose(readout_a.std, readout_b.std)
    assert not torch.allclose(load_policy(refit).stage("pose").readout.mean, readout_a.mean)  # not the new store's
    assert hasattr(readout_b, "trunk") and not hasattr(readout_a, "trunk")
    with pytest.raises(ConfigError, match=r"pose_readout_lr_scale=10.0 is invalid .*\(pose_readout='tokens'"):
        train_policy(root, tmp_path / "c", policy_config=cfg, train_config=still.replace(pose_readout_lr_scale=10.0),
                     show_progress=False)


def test_init_from_may_drop_the_heads_images_and_keeps_the_readout(tmp_path):
    """A run with head_reads_images=False from a keypoint policy takes its pose stage (the readout and its
    normalization) and starts the semantic encoder and the head fresh, with the run's own state and action
    normalization; a change of the teacher settings alone loads everything; any other change is refused."""
    import dataclasses

    from geoalign_rl.policy.checkpoint import load_policy

    root, other, cfg = _readout_setup(tmp_path)
    cfg = dataclasses.replace(cfg, pose_readout="keypoints")
    first = train_policy(root, tmp_path / "a", policy_config=cfg, train_config=config(3), show_progress=False)
    still = TrainConfig.from_preset("tiny", steps=1, lr=1e-12, ckpt_every=2, log_every=1)
    blind = dataclasses.replace(cfg, head_reads_images=False, horizon=cfg.horizon + 1)
    with pytest.raises(ConfigError, match=r"differs from the run's in \['head_reads_images', 'horizon'\]"):
        train_policy(root, tmp_path / "x", policy_config=blind, train_config=still, show_progress=False, init_from=first)
    blind = dataclasses.replace(cfg, head_reads_images=False, pose_teacher_prob=1.0)  # taught otherwise: allowed
    runs = {name: train_policy(other, tmp_path / name, policy_config=blind, train_config=still, show_progress=False,
                               init_from=source) for name, source in (("b", first), ("refit", None))}
    a, b, refit = (load_policy(p).state_dict() for p in (first, runs["b"], runs["refit"]))

    def same(x, y, prefix):
        names = [k for k in y if k.startswith(prefix)]
        assert names, prefix
        return all(k in x and x[k].shape == y[k].shape and torch.allclose(x[k].float(), y[k].float(), atol=1e-6)
                   for k in names)

    assert same(a, b, "module.pose.") and not same(refit, b, "module.pose.module.readout.trunk")
    for stage in ("module.preprocess.", "module.postprocess."):  # this run's own fit, not the source's
        assert same(refit, b, stage) and not same(a, b, stage)
    for stage in ("module.head.", "module.semantic."):  # fresh: the same draw as the run without init_from
        assert same(refit, b, stage) and not same(a, b, stage)
    assert load_policy(runs["b"]).stage("semantic").encoder.num_views == 0

    taught = train_policy(root, tmp_path / "t", policy_config=dataclasses.replace(cfg, pose_teacher_prob=0.5),
                          train_config=still, show_progress=False, init_from=first)
    assert same(a, load_policy(taught).state_dict(), "module.")  # the teacher settings alone: every weight


def test_each_batch_ends_with_the_share_of_rollout_rows(tmp_path, monkeypatch):
    """The batches the trainer gets: round(share * B) rows from the rollout store, all padding; the rest
    from the demonstrations, with their chunks."""
    from geoalign_rl import keys
    import geoalign_rl.training.behavior_cloning as bc

    root, rollouts, cfg = _readout_setup(tmp_path)
    got = {}

    class Stop(Exception):
        pass

    class CapturingTrainer:
        def __init__(self, loss, sample, *args, **kwargs):
            got["batch"] = sample(torch.Generator().manual_seed(0), 8)
            raise Stop

    monkeypatch.setattr(bc, "Trainer", CapturingTrainer)
    from tests.conftest import write_aloha_shaped_store

    scenes = write_aloha_shaped_store(tmp_path / "scenes", lengths=(1, 1, 1), oracle_dims=13)  # one frame each
    with pytest.raises(Stop):
        train_policy(root, tmp_path / "run", policy_config=cfg, train_config=config(2), show_progress=False,
                     pose_demos=[rollouts, scenes], pose_share=[0.25, 0.125])
    batch = got["batch"]
    pad = batch[keys.ACTION_IS_PAD]
    assert batch.batch_size == (8,) and pad[5:].all() and not pad[:5, 0].any()
    assert bool((batch[keys.STEP][5:7] < 7).all())  # the rollouts are 7 and 5 steps long
    assert batch[keys.STEP][7].item() == 0  # the scenes store's one-frame episodes
    assert batch[keys.OBJECT_POSE].shape == (8, 13) and batch[keys.STATE].shape == (8, 14)


def test_a_ray_readout_trains_on_the_stores_calibration_and_runs_in_eval(tmp_path):
    """--pose-keypoint-rays: the pose stage reads each camera's calibration from the batches and from the env;
    a store without calibration is refused in one line before a run is pinned."""
    from geoalign_rl.cli import main
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "oracle", oracle_dims=16, calibration=True)
    cfg = policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True, pose_readout="keypoints",
                                  pose_keypoint_rays=True)
    from geoalign_rl.policy.actor import make_policy

    assert any("intrinsic" in str(k) for k in make_policy(cfg).module["pose"].in_keys)
    train = TrainConfig.from_preset("tiny", steps=2, ckpt_every=2, log_every=1)
    train_policy(root, tmp_path / "run", policy_config=cfg, train_config=train.replace(val_episodes=1, val_every=2),
                 show_progress=False)
    assert (tmp_path / "run" / "scalars" / "val_position_error_cm_block.csv").exists()  # held-out frames read too
    policy = load_policy(tmp_path / "run" / "policy")
    assert policy.config.pose_keypoint_rays and policy.stage("pose").readout.rays
    plain = write_aloha_shaped_store(tmp_path / "plain", oracle_dims=16)
    with pytest.raises(ConfigError, match=r"pose_keypoint_rays=True \(--pose-keypoint-rays\) is invalid for .*plain: it has "
                                          "no camera calibration"):
        train_policy(plain, tmp_path / "refused", policy_config=cfg, train_config=train, show_progress=False)
    assert not (tmp_path / "refused" / "run.json").exists()
    with pytest.raises(ConfigError, match="pose_keypoint_rays"):
        policy_config_for_store(DemoStore(root), "tiny", "rgb_only", object_pose_readout=True, pose_keypoint_rays=True)
    assert main(["eval", "--ckpt", str(tmp_path / "run" / "policy"), "--task", "aloha/plate_top", "--episodes", "1",
                 "--seed", "3000", "--max-steps", "2", "--out", str(tmp_path / "eval")]) == 0
    # a ray reader started from a pixel-only one keeps its trunk; only the MLP's input layer starts fresh
    train_policy(root, tmp_path / "pixels", policy_config=cfg.replace(pose_keypoint_rays=False), train_config=train,
                 show_progress=False)
    train_policy(root, tmp_path / "from_pixels", policy_config=cfg, train_config=train.replace(steps=1, ckpt_every=1, lr=1e-12),
                 show_progress=False, init_from=tmp_path / "pixels" / "policy")
    source, started = (load_policy(tmp_path / r / "policy").stage("pose").readout for r in ("pixels", "from_pixels"))
    torch.testing.assert_close(started.trunk[0].weight, source.trunk[0].weight)
    torch.testing.assert_close(started.mlp[2].weight, source.mlp[2].weight)
    assert started.mlp[0].weight.shape != source.mlp[0].weight.shape
