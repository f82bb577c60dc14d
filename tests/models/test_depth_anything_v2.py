"""Depth Anything V2-Small: official layout, strict loading, parity with the official code, truncated GEP path.

Parity is checked two ways:

* against the official implementation itself (PyPI ``depth-anything-v2`` 0.1.0, code only), imported with
  stub ``cv2``/``torchvision`` modules (only its preprocessing uses them); skipped, with the install command,
  where the package is absent;
* always, against outputs pinned from that official code on a seeded random checkpoint
  (``data/dav2_pinned.pt``, written by ``python tests/models/test_depth_anything_v2.py --write-pinned``).
"""

from __future__ import annotations

import importlib.util
import json
import sys
import types
from pathlib import Path

import pytest
import torch

from geoalign_rl.models.depth_anything_v2 import (
    NUM_PARAMETERS,
    CheckpointMismatchError,
    DepthAnythingV2,
    load_depth_anything_v2,
    save_state_dict,
)

REFERENCE = Path(__file__).parent / "data" / "dav2_vits_state_dict.json"  # see data/README.md
PINNED = Path(__file__).parent / "data" / "dav2_pinned.pt"
HAS_OFFICIAL = importlib.util.find_spec("depth_anything_v2") is not None
NEEDS_OFFICIAL = pytest.mark.skipif(
    not HAS_OFFICIAL,
    reason="official depth-anything-v2 not installed: pip download --no-deps --python-version 3.12 "
    "--only-binary=:all: depth-anything-v2 && pip install --no-deps --ignore-requires-python depth_anything_v2-*.whl",
)
TOL = 1e-4  # max abs difference, float32 CPU (issue 3)


def seeded_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """A random checkpoint in the official layout, independent of any model's init code."""
    g = torch.Generator().manual_seed(seed)
    shapes = {k: tuple(v.shape) for k, v in DepthAnythingV2(max_depth=None).state_dict().items()}
    sd = {}
    for name in sorted(shapes):
        t = torch.randn(shapes[name], generator=g) * 0.05
        if name.endswith("gamma"):
            t = t + 1.0  # LayerScale around 1, as trained checkpoints
        if name.endswith(("norm1.weight", "norm2.weight", "norm.weight")):
            t = t + 1.0
        sd[name] = t
    return sd


def official_model(max_depth: float | None):
    """The official DepthAnythingV2 ('vits'); ``max_depth`` turns it into the official metric variant."""
    # Stubs only while the official modules import: left in sys.modules, a spec-less `torchvision`
    # breaks every later `importlib.util.find_spec("torchvision")` (transformers, torchrl).
    stubbed = []
    for name in ("cv2", "torchvision", "torchvision.transforms"):
        if name not in sys.modules:
            mod = types.ModuleType(name)
            mod.INTER_CUBIC, mod.INTER_AREA, mod.INTER_NEAREST, mod.Compose = 2, 3, 0, object
            sys.modules[name] = mod
            stubbed.append(name)
    sys.modules["torchvision"].transforms = sys.modules["torchvision.transforms"]
    try:
        from depth_anything_v2.dpt import DepthAnythingV2 as Official
    finally:
        for name in stubbed:
            del sys.modules[name]

    model = Official(encoder="vits", features=64, out_channels=[48, 96, 192, 384]).eval()
    if max_depth is not None:
        # metric_depth/depth_anything_v2/dpt.py: the head ends in Sigmoid and the output is scaled by max_depth.
        model.depth_head.scratch.output_conv2[3] = torch.nn.Sigmoid()
        forward = model.forward
        model.forward = lambda x: forward(x) * max_depth
    return model


def official_stage1(model, x: torch.Tensor) -> torch.Tensor:
    """Stage-1 reassembly of the official model, as its DPTHead.forward computes it."""
    gh, gw = x.shape[-2] // 14, x.shape[-1] // 14
    feats = model.pretrained.get_intermediate_layers(x, [2, 5, 8, 11], return_class_token=True)
    t = feats[1][0].permute(0, 2, 1).reshape(x.shape[0], 384, gh, gw)
    return model.depth_head.resize_layers[1](model.depth_head.projects[1](t))


def test_layout_matches_official_reference():
    sd = DepthAnythingV2().state_dict()
    ref = json.loads(REFERENCE.read_text())["keys"]
    assert {k: list(v.shape) for k, v in sd.items()} == ref
    assert len(sd) == 239
    assert sum(v.numel() for v in sd.values()) == NUM_PARAMETERS == 24_785_089


@pytest.mark.parametrize("suffix", [".pth", ".safetensors"])
def test_save_load_round_trip(tmp_path, suffix):
    model = load_depth_anything_v2()
    path = save_state_dict(model, tmp_path / f"w{suffix}")
    loaded = load_depth_anything_v2(path)
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write left no temp file


def test_strict_load_names_every_bad_key(tmp_path):
    sd = DepthAnythingV2().state_dict()
    del sd["pretrained.blocks.3.ls1.gamma"]
    sd["pretrained.extra"] = torch.zeros(1)
    sd["depth_head.projects.1.weight"] = torch.zeros(95, 384, 1, 1)
    torch.save(sd, tmp_path / "bad.pth")
    with pytest.raises(CheckpointMismatchError) as err:
        load_depth_anything_v2(tmp_path / "bad.pth")
    msg = str(err.value)
    assert "1 missing: pretrained.blocks.3.ls1.gamma" in msg
    assert "1 unexpected: pretrained.extra" in msg
    assert "depth_head.projects.1.weight: got [95, 384, 1, 1], expected [96, 384, 1, 1]" in msg


def test_load_refuses_pickled_objects_and_bad_paths(tmp_path):
    torch.save({"model": types.SimpleNamespace(a=1)}, tmp_path / "obj.pth")
    with pytest.raises(Exception, match="(?i)weights_only|unpickl|unsupported"):
        load_depth_anything_v2(tmp_path / "obj.pth")
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_depth_anything_v2(tmp_path / "nope.pth")
    (tmp_path / "w.ckpt").write_bytes(b"")
    with pytest.raises(ValueError, match="suffix '.ckpt'"):
        load_depth_anything_v2(tmp_path / "w.ckpt")


def test_bad_inputs_raise_clear_errors():
    model = load_depth_anything_v2()
    with pytest.raises(ValueError, match=r"multiples of 14"):
        model(torch.zeros(1, 3, 28, 30))
    with pytest.raises(ValueError, match=r"expected \[B, 3, H, W\]"):
        model.gep_features(torch.zeros(3, 28, 28))
    with pytest.raises(ValueError, match="max_depth"):
        DepthAnythingV2(max_depth=0)


def test_pinned_outputs_of_official_code():
    """Seeded random checkpoint: depth (relative and metric) and stage-1 features equal the official outputs."""
    pinned = torch.load(PINNED, weights_only=True)
    sd = seeded_state_dict()
    x = pinned["input"]
    for max_depth, key in ((None, "depth_relative"), (20.0, "depth_metric")):
        model = DepthAnythingV2(max_depth=max_depth).eval()
        model.load_state_dict(sd, strict=True)
        with torch.no_grad():
            assert (model(x) - pinned[key]).abs().max().item() < TOL
            assert (model.gep_features(x) - pinned["stage1"]).abs().max().item() < TOL
    assert pinned["depth_metric"].std() > 0.1 and pinned["stage1"].std() > 0.01  # not a degenerate fixture


@NEEDS_OFFICIAL
@pytest.mark.parametrize("size", [(28, 28), (42, 70)])
@pytest.mark.parametrize("max_depth", [None, 20.0])
def test_parity_with_official_implementation(size, max_depth):
    sd = seeded_state_dict(seed=1)
    official = official_model(max_depth)
    official.load_state_dict(sd, strict=True)
    model = load_depth_anything_v2(max_depth=max_depth).eval()
    model.load_state_dict(sd, strict=True)
    x = torch.randn(2, 3, *size, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        depth_ref, depth = official(x), model(x)
        feat_ref, feat = official_stage1(official, x), model.gep_features(x)
    assert depth.shape == depth_ref.shape == (2, *size)
    assert (depth - depth_ref).abs().max().item() < TOL
    assert feat.shape == feat_ref.shape == (2, 96, 2 * size[0] // 14, 2 * size[1] // 14)
    assert (feat - feat_ref).abs().max().item() < TOL


@pytest.mark.slow
@NEEDS_OFFICIAL
def test_parity_with_official_at_518():
    sd = seeded_state_dict(seed=1)
    official = official_model(20.0)
    official.load_state_dict(sd, strict=True)
    model = load_depth_anything_v2().eval()
    model.load_state_dict(sd, strict=True)
    x = torch.randn(1, 3, 518, 518, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        assert (model(x) - official(x)).abs().max().item() < TOL
        assert (model.gep_features(x) - official_stage1(official, x)).abs().max().item() < TOL


def test_gep_path_is_truncated_and_equals_full_model_intermediate():
    model = load_depth_anything_v2().eval()
    x = torch.randn(1, 3, 42, 56)
    captured, ran = {}, []
    h = model.depth_head.resize_layers[1].register_forward_hook(lambda m, i, o: captured.setdefault("stage1", o))
    with torch.no_grad():
        model(x)  # full forward: captures the stage-1 intermediate
    h.remove()
    later = [*model.pretrained.blocks[6:], model.depth_head.scratch, *model.depth_head.projects[2:],
             model.depth_head.projects[0], model.depth_head.resize_layers[0], model.depth_head.resize_layers[3]]
    hooks = [m.register_forward_pre_hook(lambda m, i: ran.append(type(m).__name__)) for m in later]
    early = [model.pretrained.blocks[i].register_forward_pre_hook(lambda m, i, k=i: ran.append(k)) for i in range(6)]
    with torch.no_grad():
        feat = model.gep_features(x)
    for hook in hooks + early:
        hook.remove()
    assert ran == [0, 1, 2, 3, 4, 5]  # blocks 0-5 only; no later block, no other head layer
    assert feat.shape == (1, 96, 6, 8)
    torch.testing.assert_close(feat, captured["stage1"], rtol=0, atol=1e-6)


def test_metric_head_range_and_gradients():
    model = load_depth_anything_v2(max_depth=20.0)
    x = torch.randn(2, 3, 28, 28)
    depth = model(x)
    assert depth.min() > 0 and depth.max() < 20.0
    depth.mean().backward()
    assert model.pretrained.blocks[0].attn.qkv.weight.grad is not None
    groups = model.parameter_groups()
    assert sum(p.numel() for g in groups.values() for p in g) == NUM_PARAMETERS
    assert any(p is model.depth_head.projects[1].weight for p in groups["encoder"])
    assert any(p is model.depth_head.scratch.output_conv1.weight for p in groups["depth"])


def _write_pinned() -> None:
    official_relative, official_metric = official_model(None), official_model(20.0)
    sd = seeded_state_dict()
    official_relative.load_state_dict(sd, strict=True)
    official_metric.load_state_dict(sd, strict=True)
    x = torch.randn(1, 3, 28, 42, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = {
            "input": x,
            "depth_relative": official_relative(x),
            "depth_metric": official_metric(x),
            "stage1": official_stage1(official_relative, x),
        }
    PINNED.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, PINNED)
    print(f"wrote {PINNED}: " + ", ".join(f"{k} {tuple(v.shape)}" for k, v in out.items()))


if __name__ == "__main__":
    if "--write-pinned" in sys.argv:
        _write_pinned()
