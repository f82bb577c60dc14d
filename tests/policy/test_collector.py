"""The actor inside TorchRL: one action per step with replanning, batched and unbatched, in a Collector;
what tells the six variants apart (which inputs reach the action, which parameters they hold)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys, make_policy
from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2, save_state_dict
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.config import VARIANTS
from geoalign_rl.policy.replanning import ReplanningPolicy
from toy_env import MultiCamToyEnv


def _env(batch=()):
    return TransformedEnv(MultiCamToyEnv(batch_size=batch), InitTracker())


class _CountingActor(torch.nn.Module):
    """Records the batch size of every call of the wrapped actor."""

    def __init__(self, actor):
        super().__init__()
        self.actor, self.calls = actor, []

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.actor, name)

    def forward(self, td):
        self.calls.append(td.batch_size.numel())
        return self.actor(td)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_runs_in_a_collector(variant, tiny_policy):
    policy = ReplanningPolicy(tiny_policy(variant))
    env = _env((2,))
    collector = Collector(env, policy, frames_per_batch=6, total_frames=6)
    for batch in collector:
        assert batch[keys.ACTION].shape == (2, 3, 3)
        assert batch[keys.ACTION_CHUNK].shape == (2, 3, 4, 3)
        assert torch.isfinite(batch[keys.ACTION]).all()
    collector.shutdown()


GEOMETRY_VARIANTS = tuple(v for v in VARIANTS if v != "rgb_only")
STATE_QUERY_VARIANTS = ("geoalign", "no_post_training", "unfrozen_encoder")
CAMERAS = tiny_config().camera_names


def _observation(seed: int, batch=(2,)) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (*batch, 3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in CAMERAS}, batch_size=batch)
    td[keys.STATE] = torch.randn(*batch, 5, generator=g)
    td[keys.INSTRUCTION] = "pick the cube"
    return td


def _run_stages(actor, td: TensorDict, gep_images: TensorDict | None = None) -> TensorDict:
    """Runs the actor's stages one by one on ``td`` (deterministic noise); the ``gep`` stage alone
    reads its camera images from ``gep_images`` when given. Returns every intermediate."""
    td = td.clone()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for name, stage in actor.module.items():
            if name == "gep" and gep_images is not None:
                td.update(stage(gep_images.clone()).select(*stage.out_keys))
            else:
                stage(td)
    return td


@pytest.mark.parametrize("variant", VARIANTS)
def test_gep_images_reach_the_action_only_in_geometry_variants(variant, tiny_policy):
    actor = tiny_policy(variant)
    obs, other = _observation(0), _observation(1)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        full = actor(obs.clone())[keys.ACTION_CHUNK]
    same = _run_stages(actor, obs)
    torch.testing.assert_close(same[keys.ACTION_CHUNK], full, rtol=0, atol=0)  # stage by stage = the actor
    changed = _run_stages(actor, obs, gep_images=other.select(*(keys.image_key(c) for c in CAMERAS)))
    # the semantic stage saw the same images in both runs: only the GEP input differs
    assert torch.equal(changed[keys.VLM_TOKENS], same[keys.VLM_TOKENS])
    if variant in GEOMETRY_VARIANTS:
        assert not torch.equal(changed[keys.GEO_GRID], same[keys.GEO_GRID])
        assert (changed[keys.ACTION_CHUNK] - same[keys.ACTION_CHUNK]).abs().max() > 1e-4
    else:
        assert "gep" not in actor.module.keys() and keys.GEO_GRID not in changed.keys(True)
        assert torch.equal(changed[keys.ACTION_CHUNK], same[keys.ACTION_CHUNK])


@pytest.mark.parametrize("variant", GEOMETRY_VARIANTS)
def test_state_reaches_the_geometry_tokens_only_in_state_query_variants(variant, tiny_policy):
    actor = tiny_policy(variant)
    obs = _observation(0)
    moved = obs.clone()
    moved[keys.STATE] = obs[keys.STATE] + torch.tensor([0.5, -0.3, 0.2, 0.1, -0.4])
    a, b = _run_stages(actor, obs), _run_stages(actor, moved)
    assert torch.equal(a[keys.GEO_GRID], b[keys.GEO_GRID])  # same images, same grid
    if variant in STATE_QUERY_VARIANTS:
        assert (a[keys.GEO_TOKENS] - b[keys.GEO_TOKENS]).abs().max() > 1e-4
        assert not torch.allclose(a[keys.GEO_ATTENTION], b[keys.GEO_ATTENTION])
    else:  # learned slots / pooled static tokens: the state never reaches Z_geo
        assert torch.equal(a[keys.GEO_TOKENS], b[keys.GEO_TOKENS])
        assert torch.equal(a[keys.GEO_ATTENTION], b[keys.GEO_ATTENTION])
    if variant == "no_spatial_query":  # global average pooling: uniform weight 1 / L_g over the grid
        attn = a[keys.GEO_ATTENTION]
        torch.testing.assert_close(attn, torch.full_like(attn, 1.0 / attn[0, 0, 0].numel()))


ALIGNER = "module.aligner.module.aligner."
STATE_TO_QUERY = {ALIGNER + k for k in ("state_encoder.0.weight", "state_encoder.0.bias", "state_encoder.2.weight",
                                        "state_encoder.2.bias", "state_norm.weight", "state_norm.bias",
                                        "query_proj.weight", "query_proj.bias")}
CROSS_ATTENTION = {ALIGNER + k for k in ("attn.in_proj_weight", "attn.in_proj_bias", "attn.out_proj.weight",
                                         "attn.out_proj.bias")}
POOLING = {ALIGNER + "pool_proj.weight", ALIGNER + "pool_proj.bias"}


def test_variants_differ_only_in_the_parameters_their_definition_names(tiny_policy):
    shapes = {v: {k: tuple(t.shape) for k, t in tiny_policy(v).state_dict().items()} for v in VARIANTS}
    full = shapes["geoalign"]
    assert STATE_TO_QUERY | CROSS_ATTENTION <= set(full) and not POOLING & set(full)
    assert ALIGNER + "query_pos" in full  # P_q, the learned slots every aligner has
    # same modules and shapes; they differ in weights (no_post_training) and freezing (unfrozen_encoder)
    assert shapes["no_post_training"] == full and shapes["unfrozen_encoder"] == full
    # w/o state queries: Q = P_q, so the state-to-query MLP E_s, its norm and W_q are gone, nothing else
    assert set(shapes["no_state_queries"]) == set(full) - STATE_TO_QUERY
    # w/o spatial querying: no state queries and no cross-attention; a pooling projection W_p instead
    assert set(shapes["no_spatial_query"]) == (set(full) - STATE_TO_QUERY - CROSS_ATTENTION) | POOLING
    # rgb_only: no GEP and no aligner; every other parameter is geoalign's, same shape
    rgb = shapes["rgb_only"]
    assert set(rgb) == {k for k in full if not k.startswith(("module.gep.", "module.aligner."))}
    assert all(full[k] == shape for variant in VARIANTS for k, shape in shapes[variant].items() if k in full)

    def trainable_backbone(variant):
        return {p.requires_grad for p in tiny_policy(variant).stage("gep").encoder.backbone.parameters()}

    assert trainable_backbone("unfrozen_encoder") == {True}
    assert all(trainable_backbone(v) == {False} for v in GEOMETRY_VARIANTS if v != "unfrozen_encoder")


def test_no_post_training_loads_the_base_gep_weights(tmp_path):
    torch.manual_seed(0)
    post = save_state_dict(load_depth_anything_v2(), tmp_path / "post.safetensors")
    base = save_state_dict(load_depth_anything_v2(), tmp_path / "base.safetensors")
    cfg = tiny_config(gep_checkpoint=str(post), gep_base_checkpoint=str(base))
    key = "pretrained.blocks.0.attn.qkv.weight"
    want = {p: load_depth_anything_v2(p).state_dict()[key] for p in (post, base)}
    for variant, path in (("geoalign", post), ("no_post_training", base), ("unfrozen_encoder", post)):
        got = make_policy(cfg, variant=variant).stage("gep").encoder.backbone.state_dict()[key]
        assert torch.equal(got, want[path]), variant
    assert not torch.equal(want[post], want[base])


def test_unbatched_rollout_has_no_spurious_batch_dim(tiny_policy):
    policy = ReplanningPolicy(tiny_policy("rgb_only"), replan_every=2)
    out = _env().rollout(5, policy, break_when_any_done=False)
    assert out.batch_size == (5,)
    assert out[keys.ACTION].shape == (5, 3) and out[keys.ACTION_CHUNK].shape == (5, 4, 3)
    # actions are read off the cached chunk: step k executes chunk[k % replan_every]
    chunk = out[keys.ACTION_CHUNK]
    torch.testing.assert_close(out[keys.ACTION][1], chunk[1, 1])
    assert torch.equal(chunk[0], chunk[1]) and not torch.equal(chunk[1], chunk[2])  # replanned at step 2


def test_partial_resets_replan_only_the_reset_sub_envs(tiny_policy):
    actor = tiny_policy("rgb_only")
    counting = _CountingActor(actor)
    policy = ReplanningPolicy(actor, replan_every=4)
    policy.wrapper.actor = counting
    # sub-env 0 ends after 3 steps, sub-env 1 after 4: sub-env 0 replans alone at step 3
    out = _env((2,)).rollout(4, policy, break_when_any_done=False)
    assert counting.calls == [2, 1]
    chunk = out[keys.ACTION_CHUNK]  # [2 envs, 4 steps, H, A]
    assert torch.equal(chunk[1, 2], chunk[1, 3]) and not torch.equal(chunk[0, 2], chunk[0, 3])
    with pytest.raises(ValueError, match="replan_every"):
        ReplanningPolicy(actor, replan_every=5)


def test_unbatched_env_in_a_collector(tiny_policy):
    collector = Collector(_env(), ReplanningPolicy(tiny_policy("rgb_only")), frames_per_batch=5, total_frames=5)
    for batch in collector:
        assert batch.batch_size == (5,) and batch[keys.ACTION].shape == (5, 3)
        assert batch["is_init"].squeeze(-1).tolist() == [True, False, False, True, False]  # 3-step episodes
    collector.shutdown()
