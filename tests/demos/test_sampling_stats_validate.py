"""Chunked sampling, normalization statistics, and validation of damaged stores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.demos import ActionChunkSampler, DemoStore, DemoWriter
from geoalign_rl.demos.stats import FeatureStats, compute_stats, load_stats, save_stats, summarize
from geoalign_rl.demos.validate import validate_store

LENGTHS = (5, 20, 9)


@pytest.fixture
def store(tmp_path, episode_factory):
    with DemoWriter(tmp_path) as w:
        for i, n in enumerate(LENGTHS):
            w.add_episode(episode_factory(n, offset=100 * i), task="toy/task", seed=i, success=True,
                          instruction=f"task {i}")
    return DemoStore(tmp_path)


def test_chunks_are_the_next_16_actions_padded_at_episode_ends(store):
    sampler = ActionChunkSampler(store, horizon=16, batch_size=8, seed=0)
    rows = torch.arange(store.num_frames)
    batch = sampler.sample_at(rows)
    chunk, pad = batch[keys.ACTION_CHUNK][..., 0], batch[keys.ACTION_IS_PAD]
    for row in rows.tolist():
        ep = batch[keys.EPISODE][row].item()
        t = batch[keys.STEP][row, 0].item()
        n = LENGTHS[ep]
        real = min(16, n - t)
        want = 100 * ep + torch.arange(t, t + real, dtype=torch.float32)
        assert torch.equal(chunk[row, :real], want)
        assert not pad[row, :real].any() and pad[row, real:].all()
        assert (chunk[row, real:] == want[-1]).all()  # padding repeats the last action
        assert batch[keys.INSTRUCTION][row] == f"task {ep}"
        assert torch.equal(batch[keys.STATE][row], torch.tensor([float(t), -float(t)]))


def test_long_horizons_are_chunked_in_pieces_with_the_same_result(store, monkeypatch):
    # The chunk transform builds [b, H, H, A]: rows go through it in pieces (all frames of a real store
    # at H = 100 took 10 GB in one pass). Pieces of one row give the same batch as one pass.
    from geoalign_rl.demos import sampling

    rows = torch.arange(store.num_frames)
    one_pass = ActionChunkSampler(store, horizon=12, obs_keys=[keys.STATE]).sample_at(rows)
    monkeypatch.setattr(sampling, "_WINDOW_ELEMENTS", 1)
    calls = []
    sampler = ActionChunkSampler(store, horizon=12, obs_keys=[keys.STATE])
    real = sampler._chunk.forward
    monkeypatch.setattr(sampler._chunk, "forward", lambda td: calls.append(td.batch_size[0]) or real(td))
    pieces = sampler.sample_at(rows)
    assert calls == [1] * store.num_frames  # one row per pass
    for key in (keys.ACTION_CHUNK, keys.ACTION_IS_PAD, keys.STATE):
        assert torch.equal(pieces[key], one_pass[key])
    # a piece keeps only its chunks, not the transform's [b, H, H, A] windows (views kept them all alive)
    chunk, pad = sampler._first_chunks(rows[:3])
    for x in (chunk, pad):
        assert x.untyped_storage().nbytes() == x.numel() * x.element_size()


def test_sampling_is_uniform_over_frames_and_reproducible(store):
    a = ActionChunkSampler(store, batch_size=4000, seed=1, obs_keys=[keys.STATE]).sample()
    b = ActionChunkSampler(store, batch_size=4000, seed=1, obs_keys=[keys.STATE]).sample()
    assert torch.equal(a[keys.ACTION_CHUNK], b[keys.ACTION_CHUNK])
    counts = torch.bincount(a[keys.EPISODE], minlength=3).float() / 4000
    assert torch.allclose(counts, torch.tensor(LENGTHS, dtype=torch.float32) / sum(LENGTHS), atol=0.03)
    last_frames = a[keys.STEP][:, 0] == torch.tensor(LENGTHS)[a[keys.EPISODE]] - 1
    assert last_frames.any()  # episode ends are trained on too


def test_obs_keys_subset_and_bad_arguments(store):
    batch = ActionChunkSampler(store, batch_size=2, obs_keys=[keys.image_key("cam")], seed=0).sample()
    assert keys.depth_key("cam") not in batch.keys(include_nested=True)
    assert batch[keys.image_key("cam")].dtype == torch.uint8
    with pytest.raises(KeyError, match="not in the store"):
        ActionChunkSampler(store, obs_keys=[keys.image_key("nope")])
    with pytest.raises(ValueError, match="horizon=0"):
        ActionChunkSampler(store, horizon=0)


def test_stats_match_torch_and_round_trip(store, tmp_path):
    stats = compute_stats(store)
    actions = torch.cat([store.episode(i)[keys.ACTION] for i in range(3)])
    a = stats["action"]
    assert torch.allclose(a.mean, actions.mean(0)) and torch.allclose(a.std, actions.std(0, correction=0))
    assert torch.equal(a.min, actions.min(0).values) and torch.equal(a.max, actions.max(0).values)
    assert a.count == sum(LENGTHS) and set(stats) == {"observation/state", "action"}
    save_stats(stats, tmp_path / "s" / "stats.json")
    back = load_stats(tmp_path / "s" / "stats.json")
    assert torch.allclose(back["action"].std, a.std)
    x = torch.randn(5, 3) * 10
    assert torch.allclose(a.unnormalize(a.normalize(x)), x, atol=1e-4)
    constant = FeatureStats.from_tensor(torch.ones(4, 2))
    assert torch.equal(constant.normalize(torch.full((2,), 3.0)), torch.zeros(2))
    summary = summarize(store)
    assert (summary["episodes"], summary["successes"], summary["frames"]) == (3, 3, sum(LENGTHS))
    assert summary["length"] == {"min": 5, "mean": 34 / 3, "max": 20}


def test_validate_clean_store(store):
    assert validate_store(store.root) == []


def test_validate_names_the_corrupt_episode(store):
    # flip one byte inside episode 1's image rows
    spec = store.schema["observation/image/cam"]
    row_bytes = int(np.prod(spec["shape"]))
    path = store.file_of("observation/image/cam")
    data = bytearray(path.read_bytes())
    data[(LENGTHS[0] + 3) * row_bytes + 5] ^= 0xFF
    path.write_bytes(bytes(data))
    problems = validate_store(store.root)
    assert [p.where for p in problems] == ["episode_000001"]
    assert "checksum mismatch" in problems[0].message


def test_validate_reports_inconsistent_done_and_success(tmp_path, episode_factory):
    bad = episode_factory(6)
    bad[("next", keys.DONE)][2] = True
    with DemoWriter(tmp_path) as w:
        w.add_episode(episode_factory(4), task="t/t", seed=0, success=True, instruction="")
        w.add_episode(bad, task="t/t", seed=1, success=True, instruction="")
        w.add_episode(episode_factory(3), task="t/t", seed=2, success=False, instruction="")
    problems = {p.where: p.message for p in validate_store(tmp_path)}
    assert set(problems) == {"episode_000001", "episode_000002"}
    assert "done is set before the last frame at steps [2]" in problems["episode_000001"]
    assert "success=False" in problems["episode_000002"]


def test_validate_reports_truncated_files_and_edited_manifest(store):
    path = store.file_of("action")
    path.write_bytes(path.read_bytes()[:-4])
    manifest = json.loads((store.root / "manifest.json").read_text())
    manifest["episodes"][0]["seed"] = 99
    (store.root / "manifest.json").write_text(json.dumps(manifest))
    messages = [str(p) for p in validate_store(store.root)]
    assert any("manifest checksum mismatch" in m for m in messages)
    assert any("action.bin holds" in m for m in messages)
