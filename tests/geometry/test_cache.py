"""The GEP feature cache: equals the encoder's features, memory-mapped, refuses a mismatched encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.geometry.cache import GEPFeatureCache, build_feature_cache, images_from_tensordict
from geoalign_rl.models.depth_anything_v2 import save_state_dict
from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder


def encoder(**kw) -> GEPEncoder:
    return GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32", **kw))


def test_cache_matches_encoder_features(tmp_path):
    enc = encoder()
    images = torch.randint(0, 256, (5, 2, 3, 30, 30), dtype=torch.uint8)
    cache = build_feature_cache(enc, images, tmp_path / "c", batch_size=2)
    assert isinstance(cache.features, np.memmap) and cache.features.dtype == np.float16
    ref = enc.features(images)
    torch.testing.assert_close(cache[:], ref, rtol=2e-3, atol=2e-3)  # float16 storage
    channels_last = build_feature_cache(enc, images.permute(0, 1, 3, 4, 2).numpy(), tmp_path / "c2")
    torch.testing.assert_close(channels_last[:], cache[:], rtol=2e-3, atol=2e-3)
    phi = enc.embed(cache[0:2])  # policy training embeds cached features
    assert phi.shape == (2, 2 * 16, 256)
    with pytest.raises(FileExistsError):
        build_feature_cache(enc, images, tmp_path / "c")


def test_cache_from_memmapped_tensordict_and_compatibility(tmp_path):
    n = 3
    td = TensorDict({keys.IMAGE: {"wrist": torch.randint(0, 256, (n, 3, 28, 28), dtype=torch.uint8),
                                  "base": torch.randint(0, 256, (n, 3, 28, 28), dtype=torch.uint8)}}, batch_size=[n])  # fmt: skip
    td.memmap(str(tmp_path / "store"))
    images, cams = images_from_tensordict(tmp_path / "store")
    assert cams == ["base", "wrist"] and images.shape == (3, 2, 3, 28, 28)
    assert torch.equal(images[1:3][:, 1], td.get(keys.image_key("wrist"))[1:3])
    enc = encoder()
    ckpt = save_state_dict(enc.backbone, tmp_path / "w.pth")
    enc = encoder(checkpoint=str(ckpt))
    cache = build_feature_cache(enc, images, tmp_path / "c", cameras=cams)
    cache = GEPFeatureCache(cache.path)
    cache.check_compatible(enc.config)
    with pytest.raises(ValueError, match="image_size 28 != 56"):
        cache.check_compatible(enc.config.replace(image_size=56))
    with pytest.raises(ValueError, match="checkpoint"):
        cache.check_compatible(enc.config.replace(checkpoint=None))
    with pytest.raises(KeyError, match="cameras"):
        images_from_tensordict(tmp_path / "store", ["top"])


def test_cache_from_a_demonstration_store(tmp_path):
    from geoalign_rl.demos import DemoStore, DemoWriter

    with DemoWriter(tmp_path / "demos") as writer:
        for seed, T in enumerate((3, 2)):
            frames = TensorDict({keys.STATE: torch.zeros(T, 2), keys.ACTION: torch.zeros(T, 1),
                                 keys.image_key("cam_b"): torch.randint(0, 256, (T, 3, 28, 28), dtype=torch.uint8),
                                 keys.image_key("cam_a"): torch.randint(0, 256, (T, 3, 28, 28), dtype=torch.uint8),
                                 ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}, batch_size=[T])
            writer.add_episode(frames, task="toy", seed=seed, success=True, instruction="go")
    images, cams = images_from_tensordict(tmp_path / "demos", ["cam_b", "cam_a"])
    assert cams == ["cam_b", "cam_a"] and images.shape == (5, 2, 3, 28, 28)
    store = DemoStore(tmp_path / "demos")
    assert torch.equal(images[3:5][:, 0], store.frames[keys.image_key("cam_b")][3:5])  # row i = store row i
    cache = build_feature_cache(encoder(), images, tmp_path / "c", cameras=cams)
    assert len(cache) == store.num_frames
