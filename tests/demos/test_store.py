"""The on-disk store: round trip, schema checks, atomic commits and resume, TorchRL views."""

from __future__ import annotations

import json
import pytest
import torch
from tensordict import MemoryMappedTensor
from torchrl.data import TensorStorage

from geoalign_rl import keys
from geoalign_rl.demos import DemoStore, DemoStoreError, DemoWriter


def _write(root, episode_factory, lengths=(5, 7, 4)):
    with DemoWriter(root) as w:
        for i, n in enumerate(lengths):
            w.add_episode(episode_factory(n, offset=100 * i), task="toy/task", seed=10 + i, success=i != 1,
                          instruction=f"do {i}", extra={"i": i})


def test_round_trip_keeps_every_key_dtype_and_metadata(tmp_path, episode_factory):
    _write(tmp_path, episode_factory)
    store = DemoStore(tmp_path)
    assert (store.num_episodes, store.num_frames, store.num_successes) == (3, 16, 2)
    assert store.cameras == ["cam"]
    ep = store.episode("episode_000001")
    want = episode_factory(7, offset=100)
    for key in want.keys(include_nested=True, leaves_only=True):
        assert torch.equal(ep[key], want[key]), key
    assert ep[keys.image_key("cam")].dtype == torch.uint8
    assert ep[keys.INSTRUCTION] == "do 1"
    info = store.episode_info(1)
    assert (info.task, info.seed, info.success, info.length, info.start, info.extra) == ("toy/task", 11, False, 7, 5, {"i": 1})
    assert ep[keys.EPISODE].eq(1).all() and torch.equal(ep[keys.STEP].flatten(), torch.arange(7))
    # frames are memory-mapped from the frame files, not loaded
    assert isinstance(store.frames[keys.image_key("cam")], MemoryMappedTensor)


def test_schema_mismatch_and_bad_dtypes_are_clear_errors(tmp_path, episode_factory):
    with DemoWriter(tmp_path) as w:
        w.add_episode(episode_factory(3), task="t/t", seed=0, success=True, instruction="")
        with pytest.raises(DemoStoreError, match="schema at .*observation/image/cam"):
            w.add_episode(episode_factory(3, image=4), task="t/t", seed=1, success=True, instruction="")
        bad = episode_factory(3)
        bad.set(keys.image_key("cam"), bad[keys.image_key("cam")].float())
        with pytest.raises(DemoStoreError, match="expected torch.uint8"):
            w.add_episode(bad, task="t/t", seed=1, success=True, instruction="")
        with pytest.raises(DemoStoreError, match="needs the key"):
            w.add_episode(episode_factory(3).exclude(keys.ACTION), task="t/t", seed=1, success=True, instruction="")
    assert DemoStore(tmp_path).num_episodes == 1  # failed adds committed nothing


def test_interrupted_episode_is_dropped_and_collection_resumes(tmp_path, episode_factory):
    _write(tmp_path, episode_factory, lengths=(5, 6))
    before = (tmp_path / "manifest.json").read_text()
    # A crash mid-episode: bytes appended to some frame files, manifest never replaced.
    with open(tmp_path / "frames" / "action.bin", "ab") as f:
        f.write(b"\x00" * 123)
    assert DemoStore(tmp_path).num_frames == 11  # readers see only committed rows
    with DemoWriter(tmp_path) as w:
        assert w.attempted_seeds() == {10, 11} == w.attempted_seeds("toy/task")
        assert w.attempted_seeds("other/task") == set()
        w.add_episode(episode_factory(4, offset=7), task="toy/task", seed=12, success=True, instruction="")
    store = DemoStore(tmp_path)
    assert store.num_episodes == 3 and store.num_frames == 15
    assert (tmp_path / "frames" / "action.bin").stat().st_size == 15 * 3 * 4
    assert torch.equal(store.episode(2)[keys.ACTION][:, 0], torch.arange(4.0) + 7)
    assert json.loads(before)["num_frames"] == 11


def test_one_writer_at_a_time(tmp_path):
    # flock locks belong to an open file, so a second writer conflicts even in the same process
    first = DemoWriter(tmp_path)
    try:
        with pytest.raises(DemoStoreError, match="another process"):
            DemoWriter(tmp_path)
    finally:
        first.close()
    DemoWriter(tmp_path).close()  # free again


def test_edited_manifest_is_refused(tmp_path, episode_factory):
    _write(tmp_path, episode_factory)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["episodes"][0]["success"] = False
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DemoStoreError, match="checksum mismatch"):
        DemoStore(tmp_path)
    with pytest.raises(DemoStoreError, match="checksum mismatch"):
        DemoWriter(tmp_path)


def test_not_a_store(tmp_path):
    with pytest.raises(DemoStoreError, match="not a demonstration store"):
        DemoStore(tmp_path)


def test_torchrl_storage_and_slice_sampler_stay_inside_episodes(tmp_path, episode_factory):
    _write(tmp_path, episode_factory, lengths=(20, 30, 25))
    store = DemoStore(tmp_path)
    storage = store.storage()
    assert isinstance(storage, TensorStorage) and len(storage) == 75
    rb = store.replay_buffer(batch_size=64, slice_len=8)
    for _ in range(5):
        batch = rb.sample().reshape(8, 8)
        episode = batch[keys.EPISODE]
        assert (episode == episode[:, :1]).all()  # a slice never crosses an episode
        steps = batch[keys.STEP][..., 0]
        assert (steps.diff(dim=1) == 1).all()
