"""FlowMatchingLoss: a TorchRL LossModule that overfits a tiny batch and honours the action mask."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from geoalign_rl import keys
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.loss import FlowMatchingLoss

CFG = tiny_config()


def _batch(n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (n, 3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in CFG.camera_names}, batch_size=[n])
    td[keys.STATE] = torch.randn(n, CFG.state_dim, generator=g)
    td[keys.INSTRUCTION] = "pick the cube"
    td[keys.ACTION_CHUNK] = torch.randn(n, CFG.horizon, CFG.action_dim, generator=g)
    return td


def test_is_a_torchrl_loss_with_configurable_keys(tiny_policy):
    loss = FlowMatchingLoss(tiny_policy())
    assert isinstance(loss, LossModule) and loss.out_keys == ["loss_flow"]
    assert loss.tensor_keys.action_chunk == keys.ACTION_CHUNK
    loss.set_keys(action_chunk="expert_chunk")
    td = _batch()
    td["expert_chunk"] = td.pop(keys.ACTION_CHUNK)
    assert loss(td)["loss_flow"].ndim == 0
    assert keys.GEO_TOKENS not in td.keys(True)  # the caller's batch is left as it was


def test_loss_is_the_masked_mean_over_unpadded_steps(tiny_policy):
    actor = tiny_policy()
    loss = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0))
    head = actor.stage("head").head
    head.velocity = lambda x, *args: torch.zeros_like(x)  # v = 0: the loss is the masked mean of (A - eps)^2
    td = _batch()
    pad = torch.zeros(4, CFG.horizon, dtype=torch.bool)
    pad[:, -2:] = True
    td[keys.ACTION_IS_PAD] = pad
    target = actor.processor.encode_actions(td[keys.ACTION_CHUNK], td[keys.STATE])
    eps = torch.randn(target.shape, generator=torch.Generator().manual_seed(0))  # the loss's first draw
    err = (target - eps) ** 2
    expected = err[:, :-2].sum() / err[:, :-2].numel()
    torch.testing.assert_close(loss(td)["loss_flow"], expected)
    del td[keys.ACTION_IS_PAD]
    loss.generator = torch.Generator().manual_seed(0)
    torch.testing.assert_close(loss(td)["loss_flow"], err.mean())


def test_overfitting_a_tiny_batch_drives_the_loss_down(tiny_policy):
    # the frozen-GEP training path: features are computed once and read from the batch
    torch.manual_seed(0)
    actor = tiny_policy(use_cached_features=True)
    batch = _batch(n=2)
    batch[keys.GEP_FEATURES] = actor.stage("gep").encoder.features(torch.stack(
        [batch[keys.image_key(c)] for c in CFG.camera_names], dim=1))
    loss_fn = FlowMatchingLoss(actor)
    opt = torch.optim.AdamW(actor.parameter_groups(), lr=3e-3, weight_decay=1e-5)
    losses = []
    for _ in range(40):
        loss_fn.generator = torch.Generator().manual_seed(0)  # the same noise and flow times every step
        loss = loss_fn(batch)["loss_flow"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert last < 0.5 * first, (first, last)


def _flow_loss_of(actor, td, shift_readout=0.0):
    """loss_flow of ``actor`` on ``td`` with the same drawn randomness, its readout's output bias shifted."""
    import copy

    actor = copy.deepcopy(actor)
    with torch.no_grad():
        actor.stage("pose").readout.mlp[-1].bias += shift_readout
    loss = FlowMatchingLoss(actor)
    batch = loss.draw_sample_randomness(td.clone(), torch.Generator().manual_seed(1))
    return loss(batch)["loss_flow"]


def test_pose_teacher_forcing_feeds_the_head_the_true_poses():
    """pose_teacher_prob=1, noise 0: the head reads the true poses, so the readout's output cannot move
    the flow loss; with prob 0 it does; the noise changes it; the draws are only made when on."""
    from geoalign_rl.policy.actor import make_policy

    torch.manual_seed(0)
    td = _batch()
    td[keys.OBJECT_POSE] = torch.randn(4, 5)
    for prob, noise, moved in ((1.0, 0.0, False), (0.0, 0.0, True)):
        actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5, pose_teacher_prob=prob,
                                        pose_teacher_noise=noise))
        actor.stage("pose").readout.fit(td[keys.OBJECT_POSE])
        same = torch.allclose(_flow_loss_of(actor, td), _flow_loss_of(actor, td, shift_readout=3.0))
        assert same != moved, (prob, noise)
    noisy = actor.config.replace(pose_teacher_prob=1.0, pose_teacher_noise=0.5)
    taught = make_policy(noisy)
    taught.load_state_dict(actor.state_dict())
    exact = make_policy(noisy.replace(pose_teacher_noise=0.0))
    exact.load_state_dict(actor.state_dict())
    assert not torch.allclose(_flow_loss_of(taught, td), _flow_loss_of(exact, td))
    drawn = FlowMatchingLoss(actor).draw_sample_randomness(td.clone(), torch.Generator().manual_seed(1))
    assert keys.LOSS_POSE_TEACHER not in drawn.keys(True)  # prob 0: the random streams stay as before
    drawn = FlowMatchingLoss(taught).draw_sample_randomness(td.clone(), torch.Generator().manual_seed(1))
    assert drawn[keys.LOSS_POSE_TEACHER].all() and drawn[keys.LOSS_POSE_NOISE].shape == (4, 5)


def test_pose_teacher_settings_are_checked():
    import pytest

    from geoalign_rl.config import ConfigError

    with pytest.raises(ConfigError, match="pose_teacher_prob"):
        tiny_config(variant="rgb_only", object_pose_dim=5, pose_teacher_prob=1.5)
    with pytest.raises(ConfigError, match="pose_teacher_noise"):
        tiny_config(variant="rgb_only", object_pose_dim=5, pose_teacher_noise=-1.0)
    with pytest.raises(ConfigError, match="without an object-pose readout"):
        tiny_config(variant="rgb_only", pose_teacher_prob=0.5)
    with pytest.raises(ConfigError, match="pose_teacher_noise=0.2 is invalid: expected 0 when pose_teacher_prob is 0"):
        tiny_config(variant="rgb_only", object_pose_dim=5, pose_teacher_noise=0.2)
    with pytest.raises(ConfigError, match="pose_teacher_prob"):
        tiny_config(variant="rgb_only", object_pose_dim=5, pose_teacher_prob=True)


def test_an_object_pose_readout_adds_its_regression_on_the_batch_poses():
    """loss_pose is the readout's normalized MSE on OBJECT_POSE; a batch without the poses is refused."""
    import pytest

    from geoalign_rl.policy.actor import make_policy

    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5))
    loss = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0), pose_weight=2.0)
    assert loss.out_keys == ["loss_flow", "loss_pose"] and keys.OBJECT_POSE in loss.in_keys
    td = _batch()
    poses = torch.randn(4, 5)
    td[keys.OBJECT_POSE] = poses
    readout = actor.stage("pose").readout
    readout.fit(poses)
    out = loss(td)
    with torch.no_grad():
        cond = td.exclude(keys.ACTION_CHUNK, keys.OBJECT_POSE)
        for stage in actor.conditioning_stages():
            cond = stage(cond)
        pred = cond.get(keys.OBJECT_POSE_NORMALIZED)
    torch.testing.assert_close(out["loss_pose"], 2.0 * ((pred - readout.normalize(poses)) ** 2).mean())
    out["loss_pose"].backward()  # the pose loss trains the readout
    assert readout.mlp[-1].weight.grad.abs().sum() > 0
    with pytest.raises(KeyError, match="collected with --oracle"):
        loss(td.exclude(keys.OBJECT_POSE))


def test_ignored_pose_entries_leave_the_pose_loss():
    """pose_ignore: loss_pose is the mean over the other entries; the ignored ones' targets change nothing
    (those a camera cannot tell of a symmetric body, TrainConfig.pose_mask_symmetric_yaw)."""
    import pytest

    from geoalign_rl.policy.actor import make_policy

    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5))
    td = _batch()
    td[keys.OBJECT_POSE] = torch.randn(4, 5)
    readout = actor.stage("pose").readout
    readout.fit(td[keys.OBJECT_POSE])
    loss = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0), pose_ignore=[1, 3])
    with torch.no_grad():
        cond = td.exclude(keys.ACTION_CHUNK, keys.OBJECT_POSE)
        for stage in actor.conditioning_stages():
            cond = stage(cond)
        sq = (cond.get(keys.OBJECT_POSE_NORMALIZED) - readout.normalize(td[keys.OBJECT_POSE])) ** 2  # [4, 5]
        torch.testing.assert_close(loss(td)["loss_pose"], sq[:, [0, 2, 4]].mean())
        other = td.clone()
        other[keys.OBJECT_POSE][:, [1, 3]] += 10.0
        torch.testing.assert_close(loss(other)["loss_pose"], loss(td)["loss_pose"])
        other[keys.OBJECT_POSE][:, 0] += 10.0
        assert loss(other)["loss_pose"] > loss(td)["loss_pose"]
    assert "_pose_keep" not in str(list(loss.state_dict()))  # checkpoints keep their keys
    for bad in ([5], [-1], [0, 1, 2, 3, 4]):
        with pytest.raises(ValueError, match=r"pose_ignore=.* is invalid: expected some of the readout's 5"):
            FlowMatchingLoss(actor, pose_ignore=bad)


def test_keypoint_supervision_pulls_keypoint_i_to_object_is_projected_centre():
    """keypoint_objects: object i's centre, projected with the batch's calibration, is the target of keypoint
    i of each view; centres behind the camera or outside the image are left out; the trunk gets a gradient;
    the slices of a batch drawn once compute their shares of its loss."""
    import pytest

    from geoalign_rl.policy.actor import make_policy

    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=9, pose_readout="keypoints"))
    td = _batch()  # 4 samples, 28x28 views
    cams = actor.config.camera_names
    # a camera turned 90 deg about z and moved: world (x, y, z) -> camera (y + 0.1, -x, z + 0.5)
    extrinsic = torch.tensor([[0.0, 1, 0, 0.1], [-1, 0, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    intrinsic = torch.tensor([[28.0, 0, 14], [0, 14.0, 14], [0, 0, 1]])  # fx 28, fy 14
    # object 0 at camera (0.2, -0.2, 2.0): pixel (16.8, 12.6); object 1 behind the camera; object 2 far left of it
    pose = torch.tensor([0.2, 0.1, 1.5, 0.0, 0.0, -2.0, 0.0, -2.0, 0.5]).expand(4, 9).clone()
    pose[2:, 2] = -3.0  # samples 2 and 3: object 0 behind the camera too, so the slices below differ
    td[keys.OBJECT_POSE] = pose
    for cam in cams:
        td[keys.intrinsic_key(cam)], td[keys.extrinsic_key(cam)] = intrinsic.expand(4, 3, 3).clone(), extrinsic.expand(4, 4, 4).clone()
    actor.stage("pose").readout.fit(pose + torch.randn(4, 9))
    loss = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0), keypoint_objects=[0, 3, 6],
                            keypoint_weight=2.0)
    assert keys.intrinsic_key(cams[0]) in loss.in_keys and "loss_keypoints" in loss.out_keys
    target = torch.tensor([-1 + (16.8 - 0.5) / 12, -1 + (12.6 - 0.5) / 12])  # 7 map cells: centres 0.5 .. 24.5 px
    images = torch.stack([td[keys.image_key(c)] for c in cams], 1)
    with torch.no_grad():
        kp = actor.stage("pose").readout.keypoints(images)  # [4, V, K, 2]
    expected = 2.0 * ((kp[:2, :, 0] - target) ** 2).sum(-1).mean()  # only object 0 of samples 0, 1
    out = loss(td)
    torch.testing.assert_close(out["loss_keypoints"], expected)
    out["loss_keypoints"].backward()
    assert actor.stage("pose").readout.trunk[0].weight.grad.abs().sum() > 0
    drawn = loss.draw_sample_randomness(td.clone(), torch.Generator().manual_seed(1))
    with torch.no_grad():
        whole = loss(drawn)["loss_keypoints"]
        halves = [loss(drawn[i:i + 2])["loss_keypoints"] for i in (0, 2)]
    torch.testing.assert_close(whole, expected)
    torch.testing.assert_close((halves[0] + halves[1]) / 2, whole)  # the second half has nothing to supervise
    for bad in (dict(keypoint_objects=[0]), dict(keypoint_weight=1.0), dict(keypoint_objects=[7], keypoint_weight=1.0),
                dict(keypoint_objects=[0], keypoint_weight=-1.0)):
        with pytest.raises(ValueError, match=r"keypoint_objects=.* are invalid: expected a positive weight with at most "
                                             r"16 offsets in \[0, 6\]"):
            FlowMatchingLoss(actor, **bad)
    tokens = make_policy(tiny_config(variant="rgb_only", object_pose_dim=6))
    with pytest.raises(ValueError, match="keypoint_objects=.* are invalid"):
        FlowMatchingLoss(tokens, keypoint_objects=[0], keypoint_weight=1.0)


def test_a_keypoint_readout_reads_the_images_and_only_its_own_loss_trains_it():
    """pose_readout="keypoints": the pose stage reads the camera images (not the semantic tokens); the
    flow loss leaves its trunk without a gradient and the pose loss leaves the semantic encoder without one."""
    from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout
    from geoalign_rl.policy.actor import make_policy

    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=5, pose_readout="keypoints"))
    readout = actor.stage("pose").readout
    assert isinstance(readout, KeypointPoseReadout)
    assert actor.module["pose"].in_keys[:-1] == [keys.image_key(c) for c in actor.config.camera_names]
    td = _batch()
    td[keys.OBJECT_POSE] = torch.randn(4, 5)
    readout.fit(td[keys.OBJECT_POSE])
    out = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0))(td)
    out["loss_flow"].backward(retain_graph=True)
    assert readout.trunk[0].weight.grad is None  # the head reads the prediction detached
    actor.zero_grad(set_to_none=True)
    out["loss_pose"].backward()
    assert readout.trunk[0].weight.grad.abs().sum() > 0
    semantic = actor.stage("semantic").encoder
    assert all(p.grad is None for p in semantic.parameters())
