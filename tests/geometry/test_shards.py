"""Sharded writing: the assembled dataset equals one written in one go; resumes, refuses a changed signature."""

from __future__ import annotations

import numpy as np
import pytest

from geoalign_rl.atomic import partial_dir
from geoalign_rl.geometry.dataset import FrameBuffer, RGBDWriter
from geoalign_rl.geometry.shards import ShardedRGBDWriter, shard_name
from geoalign_rl.run_lock import RunLockedError


def frames_of(episodes, seed=0) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for ep in episodes:
        for cam in ("a", "b") if ep % 2 else ("b",):
            classes = rng.integers(0, 5, (6, 5), dtype=np.uint8)
            out.append((rng.integers(0, 256, (6, 5, 3), dtype=np.uint8), rng.uniform(0.1, 2, (6, 5)).astype(np.float32),
                        np.eye(3) * (ep + 1), ep, cam, rng.uniform(0, 1, (6, 5)).astype(np.float32), classes))
    return out


def add_all(buffer, frames):
    for rgb, depth, K, ep, cam, raw, classes in frames:
        buffer.add(rgb, depth, K, episode=ep, camera=cam, raw_depth=raw, classes=classes)


def test_shards_assemble_into_the_same_dataset(tmp_path):
    one_go = RGBDWriter(tmp_path / "one", source="t")
    add_all(one_go, frames_of(range(5)))
    expected = one_go.close(seed=42, held_out=[4])
    with ShardedRGBDWriter(tmp_path / "sharded", source="t", signature={"n": 5}) as writer:
        for k, eps in enumerate(([0, 1], [2, 3], [4])):
            shard = FrameBuffer()
            add_all(shard, [f for f in frames_of(range(5)) if f[3] in eps])
            writer.write_shard(k, shard, [{"episode": e} for e in eps])
        ds = writer.finish(3, held_out=[4])
    assert not partial_dir(tmp_path / "sharded").exists()
    for name in ("rgb", "depth", "raw_depth", "intrinsics", "episode", "classes", "frame_classes"):
        assert np.array_equal(getattr(ds, name), getattr(expected, name)), name
    assert [ds.meta["cameras"][c] for c in np.load(ds.path / "camera.npy")] == [expected.meta["cameras"][c] for c in np.load(expected.path / "camera.npy")]
    assert ds.splits == expected.splits and ds.splits["test_objects"] == [4]
    assert ds.meta["episode_info"] == [{"episode": e} for e in range(5)] and ds.meta["shards"] == 3


def test_resume_keeps_finished_shards_and_refuses_another_signature(tmp_path):
    out = tmp_path / "ds"
    with ShardedRGBDWriter(out, source="t", signature={"seed": 0}) as writer:
        shard = FrameBuffer()
        add_all(shard, frames_of([0]))
        writer.write_shard(0, shard, [{}])
        with pytest.raises(RunLockedError):  # one writer at a time
            ShardedRGBDWriter(out, source="t", signature={"seed": 0}).__enter__()
        with pytest.raises(RuntimeError, match=r"shards \[1\] .* are missing"):
            writer.finish(2)
    stale = partial_dir(out) / f".{shard_name(1)}.0000.tmp"  # a shard a kill interrupted
    stale.mkdir()
    with pytest.raises(ValueError, match=r"holds shards of another render \(seed: 0 -> 1\)"):
        ShardedRGBDWriter(out, source="t", signature={"seed": 1}).__enter__()
    with ShardedRGBDWriter(out, source="t", signature={"seed": 0}) as writer:
        assert writer.finished_shards() == [0] and writer.has_shard(0) and not writer.has_shard(1)
        assert not stale.exists()
        shard = FrameBuffer()
        add_all(shard, frames_of([1]))
        writer.write_shard(1, shard, [{}])
        ds = writer.finish(2)
    assert len(ds) == 3 and ds.meta["episodes"] == 2
    with pytest.raises(FileExistsError, match="already exists"):
        ShardedRGBDWriter(out, source="t", signature={"seed": 0}).__enter__()


def test_an_assembled_store_is_memory_mapped_and_feeds_the_feature_cache(tmp_path):
    from geoalign_rl.geometry.cache import build_feature_cache
    from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder

    with ShardedRGBDWriter(tmp_path / "ds", source="t", signature={}) as writer:
        shard = FrameBuffer()
        add_all(shard, frames_of([0, 1]))
        writer.write_shard(0, shard, [{}, {}])
        ds = writer.finish(1)
    assert isinstance(ds.rgb, np.memmap) and isinstance(ds.classes, np.memmap)
    encoder = GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32", num_views=1))
    cache = build_feature_cache(encoder, ds.rgb[:, None], tmp_path / "cache")  # [N, 1, H, W, 3]: one view
    assert cache.features.shape[:2] == (len(ds), 1)
