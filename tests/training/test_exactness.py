"""The training speed-ups (issue 20) change no result.

A fixed-seed ``train_policy`` run takes the same losses and trains a policy with the same outputs as
with the code paths they replaced, kept here as the reference: the color jitter of commit c38af6d
(copied below), ``nn.MultiheadAttention`` in the aligner, the GEP embedding's three additions, the
semantic tokenizer in NCHW memory, batches made in the training loop rather than on a background
thread, and AdamW's per-tensor loop. The jitter, the batches and AdamW are bitwise the same; the
aligner, the embedding and the tokenizer reorder float sums, so the losses agree to round-off.
"""

from __future__ import annotations

import csv
import time

import pytest
import torch
from torch import Tensor

from geoalign_rl.models.gep_encoder import GEPEncoder
from geoalign_rl.models.semantic_encoder import CompactSemanticEncoder
from geoalign_rl.models.state_query_aligner import StateQueryAligner
from geoalign_rl.policy.actor import TINY_COMPONENTS
from geoalign_rl.training import behavior_cloning
from geoalign_rl.training.augment import ColorJitter
from geoalign_rl.training.behavior_cloning import train_policy
from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.trainer import Trainer

# The tiny policy with the cpu preset's convolutional tokenizer (28x28 views, 2 stride-2 layers: 7x7 tokens).
POLICY = {**TINY_COMPONENTS, "semantic": {**TINY_COMPONENTS["semantic"], "image_size": 28, "patch_size": 4,
                                          "stem": "conv"}}
STEPS = 6


# -- the reference: ColorJitter as of c38af6d ------------------------------------------------------------------
def _reference_rgb_to_hsv(rgb: Tensor) -> Tensor:
    r, g, b = rgb.unbind(-3)
    maxc, _ = rgb.max(-3)
    minc, _ = rgb.min(-3)
    delta = maxc - minc
    safe = torch.where(delta > 0, delta, torch.ones_like(delta))
    s = torch.where(maxc > 0, delta / torch.where(maxc > 0, maxc, torch.ones_like(maxc)), torch.zeros_like(maxc))
    rc, gc, bc = (maxc - r) / safe, (maxc - g) / safe, (maxc - b) / safe
    h = torch.where(maxc == r, bc - gc, torch.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.where(delta > 0, (h / 6.0) % 1.0, torch.zeros_like(h))
    return torch.stack((h, s, maxc), dim=-3)


def _reference_hsv_to_rgb(hsv: Tensor) -> Tensor:
    h, s, v = hsv.unbind(-3)
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.to(torch.int64) % 6
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [torch.stack(c, dim=-3) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))]
    out = torch.zeros_like(hsv)
    for k, c in enumerate(choices):
        out = torch.where((i == k).unsqueeze(-3), c, out)
    return out


def _reference_gray(x: Tensor) -> Tensor:
    r, g, b = x.unbind(-3)
    return (0.299 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


class ReferenceColorJitter(ColorJitter):
    """The whole batch at once, one operation after the other, hue through full HSV tensors."""

    def __call__(self, images: Tensor, generator: torch.Generator | None = None) -> Tensor:
        lead = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:]).float() / 255.0
        n = x.shape[0]
        u = {}
        order = torch.randperm(4, generator=generator).tolist()
        for k, a in (("b", self.brightness), ("c", self.contrast), ("s", self.saturation)):
            u[k] = 1.0 + (2 * torch.rand(n, 1, 1, 1, generator=generator) - 1) * a
        hue_shift = (2 * torch.rand(n, 1, 1, generator=generator) - 1) * self.hue
        for op in order:
            if op == 0 and self.brightness > 0:
                x = (x * u["b"]).clamp(0, 1)
            elif op == 1 and self.contrast > 0:
                mean = _reference_gray(x).mean(dim=(-3, -2, -1), keepdim=True)
                x = ((x - mean) * u["c"] + mean).clamp(0, 1)
            elif op == 2 and self.saturation > 0:
                gray = _reference_gray(x)
                x = ((x - gray) * u["s"] + gray).clamp(0, 1)
            elif op == 3 and self.hue > 0:
                hsv = _reference_rgb_to_hsv(x)
                h = (hsv[:, 0] + hue_shift) % 1.0
                x = _reference_hsv_to_rgb(torch.stack((h, hsv[:, 1], hsv[:, 2]), dim=1)).clamp(0, 1)
        return (x * 255.0).round().to(torch.uint8).reshape(*lead, *images.shape[-3:])


def _reference_cross_attention(self, q: Tensor, kv: Tensor) -> tuple[Tensor, Tensor]:
    return self.attn(q, kv, kv, need_weights=True, average_attn_weights=False)


def _reference_embed(self, features: Tensor) -> Tensor:
    x = self.proj(features.flatten(3).transpose(2, 3))  # [B, V, h*w, d_g]
    return (x + self.pos_embed + self.view_embed[:, None, :]).flatten(1, 2)


@pytest.mark.parametrize("shape", [(32, 3, 112, 112), (7, 2, 3, 20, 24), (5, 3, 1, 1)])
@pytest.mark.parametrize("amounts", [(0.3, 0.4, 0.5, 0.08), (0.0, 0.4, 0.0, 0.5), (0.0, 0.0, 0.0, 0.0)])
def test_color_jitter_is_bitwise_the_reference(shape, amounts):
    images = torch.randint(0, 256, shape, dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    for seed in range(4):
        out = ColorJitter(*amounts)(images, generator=torch.Generator().manual_seed(seed))
        ref = ReferenceColorJitter(*amounts)(images, generator=torch.Generator().manual_seed(seed))
        assert torch.equal(out, ref), f"seed {seed}: {(out != ref).sum()} values differ"


def test_adamw_foreach_is_bitwise_the_per_tensor_loop():
    """The trainer's AdamW(foreach=True) takes the steps of torch's CPU default (foreach=False)."""
    g = torch.Generator().manual_seed(0)
    shapes = [(64, 32, 3, 3), (64,), (256, 96), (7,)]
    start = [torch.randn(s, generator=g) for s in shapes]
    grads = [[torch.randn(s, generator=g) for s in shapes] for _ in range(4)]
    final = {}
    for foreach in (False, True):
        params = [torch.nn.Parameter(p.clone()) for p in start]
        opt = torch.optim.AdamW(params, lr=3e-4, weight_decay=1e-5, foreach=foreach)
        for step in grads:
            for p, grad in zip(params, step):
                p.grad = grad.clone()
            opt.step()
        final[foreach] = params
    assert all(torch.equal(a, b) for a, b in zip(final[False], final[True]))


# -- train_policy, now and with the reference paths ------------------------------------------------------------
@pytest.fixture(scope="module")
def feature_cache(aloha_shaped_store, tmp_path_factory):
    """A GEP feature cache of the tiny store for the tiny policy's encoder (28x28, random weights)."""
    from geoalign_rl.geometry.cache import build_feature_cache, images_from_tensordict
    from geoalign_rl.models.gep_encoder import GEPConfig

    torch.manual_seed(0)
    encoder = GEPEncoder(GEPConfig.from_preset("cpu", num_views=2, **POLICY["gep"]))
    images, cameras = images_from_tensordict(aloha_shaped_store, ["cam_high", "cam_right_wrist"])
    return build_feature_cache(encoder, images, tmp_path_factory.mktemp("gep") / "cache", cameras=cameras).path


def _train(store, run_dir, variant, cache=None):
    """Losses per step of a fixed-seed run, and the trained policy's chunks for a few of the store's frames.

    (The chunks, not the weights, are compared: where a gradient is zero in exact arithmetic, such as an
    attention key bias's, or tiny, AdamW's normalized step turns its round-off into a difference of
    full step size that the outputs do not see.)
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from geoalign_rl import keys
    from geoalign_rl.demos import ActionChunkSampler, DemoStore
    from geoalign_rl.geometry.cache import GEPFeatureCache
    from geoalign_rl.policy.checkpoint import load_policy

    config = TrainConfig.from_preset("tiny", steps=STEPS, batch_size=8, log_every=1, ckpt_every=STEPS)
    policy = train_policy(store, run_dir, variant=variant, train_config=config, feature_cache=cache,
                          show_progress=False, **POLICY)
    with open(run_dir / "scalars" / "loss.csv") as f:
        losses = torch.tensor([float(row[1]) for row in csv.reader(f)], dtype=torch.float64)
    actor = load_policy(policy, use_cached_features=cache is not None)
    rows = torch.arange(0, 36, 5)
    batch = ActionChunkSampler(DemoStore(store), horizon=actor.config.horizon).sample_at(rows)
    if cache is not None:
        batch.set(keys.GEP_FEATURES, GEPFeatureCache(cache)[rows.numpy()])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        chunks = actor(batch.exclude(keys.ACTION_CHUNK))[keys.ACTION_CHUNK]
    return losses, chunks


@pytest.mark.parametrize("variant, cached", [("rgb_only", False), ("geoalign", False), ("geoalign", True)])
def test_training_matches_the_reference_paths(aloha_shaped_store, feature_cache, tmp_path, monkeypatch,
                                              variant, cached):
    cache = feature_cache if cached else None
    monkeypatch.setattr(behavior_cloning, "_spare_core", lambda: True)  # batches made on the background thread
    losses, chunks = _train(aloha_shaped_store, tmp_path / "now", variant, cache)
    with monkeypatch.context() as m:
        m.setattr(behavior_cloning, "ColorJitter", ReferenceColorJitter)
        m.setattr(StateQueryAligner, "cross_attention", _reference_cross_attention)
        m.setattr(GEPEncoder, "embed", _reference_embed)
        m.setattr(CompactSemanticEncoder, "channels_last", False)
        m.setattr(behavior_cloning, "_spare_core", lambda: False)
        adamw = torch.optim.AdamW
        m.setattr(torch.optim, "AdamW", lambda *a, **kw: adamw(*a, **{**kw, "foreach": False}))
        ref_losses, ref_chunks = _train(aloha_shaped_store, tmp_path / "reference", variant, cache)
    assert len(losses) == STEPS
    torch.testing.assert_close(losses, ref_losses, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(chunks, ref_chunks, rtol=1e-4, atol=1e-5)


# -- the background batches and resuming -----------------------------------------------------------------------
class _Fit(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(3))

    def forward(self, td):
        from tensordict import TensorDict

        time.sleep(0.02)  # a step long enough for the next batch to be made meanwhile
        return TensorDict({"loss_fit": ((self.w - td["x"]) ** 2).mean()}, [])


def _fit(run_dir, prefetch):
    from tensordict import TensorDict

    def sample(g, n):  # its randomness from the data generator only
        return TensorDict({"x": torch.randn(n, 3, generator=g)}, [n])

    def transform(td, g):
        td["x"] = td["x"] + torch.rand(td.batch_size[0], 1, generator=g)
        return td

    torch.manual_seed(0)
    trainer = Trainer(_Fit(), sample, TrainConfig.from_preset("tiny", steps=8, ckpt_every=3), run_dir,
                      transform=transform, show_progress=False, prefetch=prefetch)
    trainer.train()
    return trainer


def test_prefetched_batches_checkpoint_and_resume_exactly(tmp_path, monkeypatch):
    """Batches made a step ahead on a thread: the same weights and data generator as batches made in the
    loop, and a checkpoint written while the next batch was being made resumes to them too."""
    plain = _fit(tmp_path / "plain", prefetch=False)
    at_step_3 = {}
    save = Trainer.save

    def keep_step_3(self):
        path = save(self)
        if self.step == 3:
            at_step_3["bytes"] = path.read_bytes()
        return path

    monkeypatch.setattr(Trainer, "save", keep_step_3)
    ahead = _fit(tmp_path / "ahead", prefetch=True)
    (tmp_path / "resumed" / "checkpoints").mkdir(parents=True)
    (tmp_path / "resumed" / "checkpoints" / "last.pt").write_bytes(at_step_3["bytes"])
    resumed = _fit(tmp_path / "resumed", prefetch=True)  # steps 4-8 from the step-3 checkpoint
    for trainer in (ahead, resumed):
        assert torch.equal(trainer.loss_module.w, plain.loss_module.w)
        assert torch.equal(trainer.data_rng.get_state(), plain.data_rng.get_state())
        state = torch.load(trainer.checkpoint_path, weights_only=True)
        assert torch.equal(state["data_rng"], plain.data_rng.get_state())
