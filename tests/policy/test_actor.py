"""make_policy: the six variants, batch shapes, determinism, given noise, cached GEP features, gradients."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys, make_policy
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.config import VARIANTS
from geoalign_rl.policy.loss import FlowMatchingLoss
from geoalign_rl.training.config import TrainConfig

CFG = tiny_config()


def _obs(batch=(2,), seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (*batch, 3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in CFG.camera_names}, batch_size=batch)
    td[keys.STATE] = torch.randn(*batch, CFG.state_dim, generator=g)
    td[keys.INSTRUCTION] = "pick the cube"
    return td


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_builds_and_predicts(variant, tiny_policy):
    actor = tiny_policy(variant)
    names = list(actor.module.keys())
    geometry = variant != "rgb_only"
    assert ("gep" in names) == geometry and ("aligner" in names) == geometry
    assert {"semantic", "head"} <= set(names)
    for batch in [(2,), (), (2, 3)] if variant in ("geoalign", "rgb_only") else [(2,)]:
        out = actor(_obs(batch))
        assert out[keys.ACTION_CHUNK].shape == (*batch, CFG.horizon, CFG.action_dim)
        assert keys.GEO_GRID not in out.keys(True)  # intermediates are hidden by default
    assert actor.config.variant == variant


def test_deterministic_exploration_is_repeatable_and_random_is_not(tiny_policy):
    actor = tiny_policy()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = actor(_obs())[keys.ACTION_CHUNK], actor(_obs())[keys.ACTION_CHUNK]
    assert torch.equal(a, b)
    with set_exploration_type(ExplorationType.RANDOM):
        c, d = actor(_obs())[keys.ACTION_CHUNK], actor(_obs())[keys.ACTION_CHUNK]
    assert not torch.allclose(c, d)


def test_given_initial_noise_is_used_and_not_written_back(tiny_policy):
    actor = tiny_policy()
    noise = torch.randn(2, CFG.horizon, CFG.action_dim)
    td1, td2 = _obs(), _obs()
    td1[keys.FLOW_NOISE] = noise
    td2[keys.FLOW_NOISE] = noise.clone()
    torch.testing.assert_close(actor(td1)[keys.ACTION_CHUNK], actor(td2)[keys.ACTION_CHUNK])
    zeros_actor = make_policy(tiny_config(initial_noise="zeros"))
    zeros_actor.load_state_dict(actor.state_dict())
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        zero = zeros_actor(_obs())
    assert keys.FLOW_NOISE not in zero.keys(True)
    td3 = _obs()
    td3[keys.FLOW_NOISE] = torch.zeros_like(noise)
    torch.testing.assert_close(actor(td3)[keys.ACTION_CHUNK], zero[keys.ACTION_CHUNK])


def test_deterministic_gaussian_noise_is_a_function_of_episode_seed_and_state(tiny_policy):
    """The paper's Gaussian start at evaluation: repeatable per (seed, state), fresh across both, N(0, 1)."""
    head = tiny_policy().stage("head")
    state = torch.randn(64, CFG.state_dim)
    seed = torch.arange(64)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = head.initial_noise(state, seed), head.initial_noise(state.clone(), seed.clone())
        other_seed = head.initial_noise(state, seed + 1)
        other_state = head.initial_noise(state + 1e-3, seed)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(a, other_seed) and not torch.allclose(a, other_state)
    assert not torch.allclose(a[0], a[1])  # rows differ
    assert abs(float(a.mean())) < 0.1 and abs(float(a.std()) - 1.0) < 0.1  # 768 draws of N(0, 1)


def test_episode_noise_is_one_draw_per_episode_seed(tiny_policy):
    """"episode": the same N(0, 1) start for every state of an episode, another for another seed."""
    head = tiny_policy().set_inference(initial_noise="episode").stage("head")
    state = torch.randn(64, CFG.state_dim)
    seed = torch.full((64,), 7)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = head.initial_noise(state, seed)
        other_state = head.initial_noise(state + 1.0, seed)
        other_seed = head.initial_noise(state, seed + 1)
    torch.testing.assert_close(a, other_state, rtol=0, atol=0)
    torch.testing.assert_close(a[0].expand_as(a), a, rtol=0, atol=0)  # every row: the episode's draw
    assert not torch.allclose(a, other_seed)
    gaussian = tiny_policy().set_inference(initial_noise="gaussian").stage("head")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert not torch.allclose(gaussian.initial_noise(state, seed)[0], gaussian.initial_noise(state, seed)[1])
    assert abs(float(a[0].mean())) < 0.5 and 0.5 < float(a[0].std()) < 1.5  # H x A draws of N(0, 1)


def test_intermediates_and_attention_shapes(tiny_policy):
    actor = tiny_policy(keep_intermediates=True)
    out = actor(_obs())
    h, w = actor.stage("gep").encoder.grid_size
    assert out[keys.GEP_FEATURES].shape == (2, 2, 96, h, w)
    assert out[keys.GEO_GRID].shape == (2, 2 * h * w, CFG.gep.d_g)
    assert out[keys.GEO_TOKENS].shape == (2, CFG.aligner.num_queries, CFG.d_v)
    assert out[keys.GEO_ATTENTION].shape == (2, CFG.aligner.num_heads, CFG.aligner.num_queries, 2, h, w)
    assert out[keys.VLM_MASK].all()


def test_cached_features_path_matches_the_image_path(tiny_policy):
    full = tiny_policy(keep_intermediates=True)
    cached = tiny_policy(use_cached_features=True)
    cached.load_state_dict(full.state_dict())
    assert cached.module["gep"].in_keys == [keys.GEP_FEATURES]
    obs = _obs()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        ref = full(obs.clone())
        td = obs.clone()
        td[keys.GEP_FEATURES] = ref[keys.GEP_FEATURES]
        torch.testing.assert_close(cached(td)[keys.ACTION_CHUNK], ref[keys.ACTION_CHUNK])
    with pytest.raises(ValueError, match="unfrozen_encoder"):
        make_policy(CFG, variant="unfrozen_encoder", use_cached_features=True)


def _batch():
    td = _obs()
    td[keys.ACTION_CHUNK] = torch.randn(2, CFG.horizon, CFG.action_dim)
    return td


def test_no_gradient_reaches_a_frozen_gep_backbone(tiny_policy):
    actor = tiny_policy()
    FlowMatchingLoss(actor)(_batch())["loss_flow"].backward()
    enc = actor.stage("gep").encoder
    assert all(p.grad is None and not p.requires_grad for p in enc.backbone.parameters())
    assert enc.proj.weight.grad is not None and enc.proj.weight.grad.abs().sum() > 0
    assert actor.stage("aligner").aligner.query_proj.weight.grad.abs().sum() > 0
    assert [g["name"] for g in actor.parameter_groups()] == [keys.POLICY_PARAMS]


def test_unfrozen_encoder_trains_the_backbone_at_the_lower_lr(tiny_policy):
    actor = tiny_policy("unfrozen_encoder")
    FlowMatchingLoss(actor)(_batch())["loss_flow"].backward()
    enc = actor.stage("gep").encoder
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.backbone.parameters())
    assert all(set(g) == {"name", "params"} for g in actor.parameter_groups())  # the rates are TrainConfig's
    train = TrainConfig.from_preset("paper")
    groups = {g["name"]: g for g in train.optimizer_groups(actor.parameter_groups())}
    assert groups[keys.GEP_BACKBONE_PARAMS]["lr"] == pytest.approx(5e-6) and groups[keys.POLICY_PARAMS]["lr"] == 1e-4
    assert {g["weight_decay"] for g in groups.values()} == {train.weight_decay}
    ids = [id(p) for g in groups.values() for p in g["params"]]
    assert len(ids) == len(set(ids))
    scaled = {g["name"]: g["lr"] for g in train.replace(lr=1e-3).optimizer_groups(actor.parameter_groups())}
    assert scaled == {keys.POLICY_PARAMS: 1e-3, keys.GEP_BACKBONE_PARAMS: pytest.approx(1e-3 * train.encoder_lr_scale)}
    torch.optim.AdamW(actor.parameter_groups())  # accepted as is


def test_a_head_without_images_sees_the_scene_only_through_the_keypoint_readout():
    """head_reads_images=False: the semantic stage encodes the instruction alone, so with the readout's
    poses held fixed the chunk does not change when the images do; with its poses free it does."""
    import torch
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.policy.actor import make_policy, tiny_config

    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=3, pose_readout="keypoints",
                                    head_reads_images=False, initial_noise="zeros"), keep_intermediates=True).eval()
    assert actor.module["semantic"].in_keys == [keys.INSTRUCTION, keys.STATE]
    assert actor.stage("semantic").encoder.num_views == 0

    def observe(seed):
        g = torch.Generator().manual_seed(seed)
        td = TensorDict({keys.image_key(c): torch.randint(0, 256, (2, 3, 28, 28), dtype=torch.uint8, generator=g)
                         for c in actor.config.camera_names}, [2])
        td[keys.STATE] = torch.zeros(2, actor.config.state_dim)
        td[keys.INSTRUCTION] = "pick"
        return td

    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):  # the flow starts at zero: no random draw
        a, b = actor(observe(0)), actor(observe(1))
        assert not torch.allclose(a[keys.OBJECT_POSE_NORMALIZED], b[keys.OBJECT_POSE_NORMALIZED])
        assert not torch.allclose(a[keys.ACTION_CHUNK], b[keys.ACTION_CHUNK])
        pose = actor.stage("pose")
        hook = pose.register_forward_hook(lambda m, i, out: (out[0], a[keys.HEAD_STATE], *out[2:]))  # image 0's poses
        try:
            fixed = actor(observe(1))
        finally:
            hook.remove()
    torch.testing.assert_close(fixed[keys.ACTION_CHUNK], a[keys.ACTION_CHUNK])
