"""Keys follow TorchRL's canonical VLA schema and nest under one root per group."""

from __future__ import annotations

from tensordict import NonTensorData, TensorDict
import torch
from torchrl.data.vla import validate_vla_tensordict

from geoalign_rl import keys


def test_canonical_layout_validates_with_torchrl():
    td = TensorDict(
        {
            keys.image_key("base_camera"): torch.zeros(2, 3, 8, 8, dtype=torch.uint8),
            keys.STATE: torch.zeros(2, 9),
            keys.INSTRUCTION: NonTensorData("pick the cube"),
            keys.ACTION: torch.zeros(2, 7),
        },
        batch_size=[2],
    )
    assert validate_vla_tensordict(td) == []


def test_policy_intermediates_share_one_root():
    for name in ("GEP_FEATURES", "GEO_GRID", "GEO_TOKENS", "GEO_ATTENTION", "VLM_TOKENS", "FLOW_NOISE"):
        key = getattr(keys, name)
        assert key[0] == keys.POLICY and len(key) == 2
    assert keys.depth_key("c")[:2] == keys.DEPTH
    assert keys.intrinsic_key("c") != keys.extrinsic_key("c")
