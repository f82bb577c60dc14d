"""GEP encoder: shapes, features against the official DA-V2 code, embeddings, frozen/unfrozen, precision, checkpoint wiring."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.config import ConfigError
from geoalign_rl.models.depth_anything_v2 import save_state_dict
from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder, sincos_pos_embed_2d

# The official depth_anything_v2 package (code only) and the seeded official-layout checkpoint, shared
# with the DA-V2 parity tests (pytest puts this folder on sys.path).
from test_depth_anything_v2 import NEEDS_OFFICIAL, TOL, official_model, seeded_state_dict


def tiny(**kw) -> GEPEncoder:
    torch.manual_seed(0)
    return GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32", **kw))


def test_presets_and_checks():
    paper = GEPConfig.from_preset("paper")
    assert (paper.image_size, paper.num_views, paper.d_g, paper.frozen) == (518, 3, 256, True)
    cpu = GEPConfig.from_preset("cpu")
    assert cpu.image_size % 14 == 0 and cpu.image_size < 518 and cpu.num_views == 2
    assert GEPConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ConfigError, match="image_size=500"):
        GEPConfig(image_size=500)
    with pytest.raises(ConfigError, match="precision='fp16'"):
        GEPConfig(precision="fp16")


def test_paper_grid_and_token_count():
    enc = GEPEncoder(GEPConfig.from_preset("paper"))
    assert enc.grid_size == (74, 74)
    phi = enc.embed(torch.zeros(1, 3, 96, 74, 74))
    assert phi.shape == (1, 3 * 5476, 256)


def official_stage1_by_hand(official, x: torch.Tensor) -> torch.Tensor:
    """The official model's stage-1 reassembly, computed module by module (no ``get_intermediate_layers``).

    Patch embedding + CLS + interpolated position embedding, blocks 0-5 (the tap after block 5, the
    official ``intermediate_layer_idx['vits'][1]``), the final LayerNorm, patch tokens only, then the
    DPT head's ``projects[1]`` (1x1 conv 384 -> 96) and ``resize_layers[1]`` (2x transposed conv).
    """
    vit, head = official.pretrained, official.depth_head
    gh, gw = x.shape[-2] // 14, x.shape[-1] // 14
    t = vit.prepare_tokens_with_masks(x)  # [B, 1 + gh*gw, 384]
    for block in vit.blocks[:6]:
        t = block(t)
    t = vit.norm(t)[:, 1:]  # [B, gh*gw, 384]
    t = t.permute(0, 2, 1).reshape(x.shape[0], 384, gh, gw)  # [B, 384, gh, gw]
    return head.resize_layers[1](head.projects[1](t))  # [B, 96, 2gh, 2gw]


def imagenet_normalised(images: torch.Tensor) -> torch.Tensor:
    """uint8 ``[N, 3, H, W]`` -> the official ``NormalizeImage`` of ``image / 255`` (constants typed here)."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    return (images.float() / 255.0 - mean) / std


@NEEDS_OFFICIAL
def test_features_equal_official_stage1_computed_by_hand():
    """GEP features = the official DA-V2 model's stage-1 reassembly for the same weights and input."""
    enc = tiny()
    sd = seeded_state_dict(seed=4)
    enc.backbone.load_state_dict(sd, strict=True)
    official = official_model(None)  # the head's last activation does not touch stage 1
    official.load_state_dict(sd, strict=True)
    images = torch.randint(0, 256, (2, 2, 3, 28, 28), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))
    feats = enc.features(images)
    assert feats.shape == (2, 2, 96, 4, 4) and feats.dtype == torch.float32
    with torch.no_grad():
        ref = official_stage1_by_hand(official, imagenet_normalised(images.flatten(0, 1))).unflatten(0, (2, 2))
    assert ref.std() > 0.01  # not a degenerate fixture
    assert (feats - ref).abs().max().item() < TOL
    torch.testing.assert_close(enc.features(images.float()), feats)  # uint8 and float 0-255 agree


@NEEDS_OFFICIAL
def test_non_square_views_are_resized_like_official_then_center_cropped():
    """A 30x45 view: the official lower-bound Resize size (28x42), bicubic, centre crop to 28x28, then stage 1."""
    enc = tiny()
    sd = seeded_state_dict(seed=4)
    enc.backbone.load_state_dict(sd, strict=True)
    official = official_model(None)
    official.load_state_dict(sd, strict=True)
    from depth_anything_v2.util.transform import Resize

    resize = Resize(28, 28, keep_aspect_ratio=True, ensure_multiple_of=14, resize_method="lower_bound")
    w, h = resize.get_size(45, 30)  # official (width, height)
    assert (h, w) == (28, 42)
    images = torch.randint(0, 256, (1, 2, 3, 30, 45), dtype=torch.uint8, generator=torch.Generator().manual_seed(6))
    x = torch.nn.functional.interpolate(images[0].float(), size=(h, w), mode="bicubic", align_corners=False,
                                        antialias=True).clamp(0, 255)  # [2, 3, 28, 42]
    x = x[..., :, 7:35]  # centre 28 of 42 columns
    with torch.no_grad():
        ref = official_stage1_by_hand(official, imagenet_normalised(x))
    assert (enc.features(images)[0] - ref).abs().max().item() < TOL


def test_embed_is_projection_plus_sincos_plus_view_embedding():
    enc = tiny()
    feats = torch.randn(1, 2, 96, 4, 4)
    phi = enc.embed(feats)
    assert phi.shape == (1, 2 * 16, 256)
    manual = feats.flatten(3).transpose(2, 3) @ enc.proj.weight.T + enc.proj.bias
    manual = manual + sincos_pos_embed_2d(256, 4, 4) + enc.view_embed[:, None]
    torch.testing.assert_close(phi, manual.flatten(1, 2))
    same = enc.embed(torch.zeros(1, 2, 96, 4, 4))
    assert not torch.allclose(same[0, :16], same[0, 16:])  # views are told apart
    assert not torch.allclose(same[0, 0], same[0, 1])  # positions are told apart
    with pytest.raises(ValueError, match=r"expected \[B, 2, 96, 4, 4\]"):
        enc.embed(torch.zeros(1, 2, 96, 5, 4))


def test_sincos_embedding_values():
    pe = sincos_pos_embed_2d(8, 2, 3)
    assert pe.shape == (6, 8)
    # row index drives the first half, column index the second half; cos(0) = 1
    torch.testing.assert_close(pe[0], torch.tensor([0.0, 0, 1, 1, 0, 0, 1, 1]))
    assert pe[3, 0] == pytest.approx(torch.sin(torch.tensor(1.0)).item())  # row 1, col 0
    assert pe[1, 4] == pytest.approx(torch.sin(torch.tensor(1.0)).item())  # row 0, col 1


def test_frozen_backbone_gets_no_gradient_and_unfrozen_does():
    enc = tiny()
    enc.train()
    images = torch.randint(0, 256, (1, 2, 3, 28, 28), dtype=torch.uint8)
    feats = enc.features(images)
    assert not feats.requires_grad and not enc.backbone.training
    enc(images).sum().backward()
    assert enc.proj.weight.grad is not None and enc.view_embed.grad is not None
    assert all(p.grad is None for p in enc.backbone.parameters())
    assert enc.parameter_groups()["backbone"] == []

    unfrozen = tiny(frozen=False)
    unfrozen.train()
    unfrozen(images).sum().backward()
    assert unfrozen.backbone.training
    assert unfrozen.backbone.pretrained.blocks[5].mlp.fc2.weight.grad is not None
    assert unfrozen.backbone.pretrained.blocks[6].mlp.fc2.weight.grad is None  # block 6+ never runs
    assert len(unfrozen.parameter_groups()["backbone"]) > 0


def test_checkpoint_is_loaded(tmp_path):
    enc = tiny()
    path = save_state_dict(enc.backbone, tmp_path / "post.pth")
    other = tiny(checkpoint=str(path))
    for a, b in zip(enc.backbone.state_dict().values(), other.backbone.state_dict().values()):
        assert torch.equal(a, b)


def test_bfloat16_features_agree_with_float32():
    enc = tiny()
    images = torch.randint(0, 256, (1, 2, 3, 28, 28), dtype=torch.uint8)
    f32 = enc.features(images)
    enc.config.precision = "bfloat16"
    bf16 = enc.features(images)
    assert bf16.dtype == torch.float32
    cos = torch.nn.functional.cosine_similarity(f32.flatten(), bf16.flatten(), dim=0)
    assert cos > 0.99


def test_bad_images_raise():
    enc = tiny()
    with pytest.raises(ValueError, match="expected num_views=2"):
        enc.features(torch.zeros(1, 3, 3, 28, 28))
    with pytest.raises(ValueError, match=r"expected \[B, V, 3, H, W\]"):
        enc.features(torch.zeros(1, 2, 28, 28, 3))
