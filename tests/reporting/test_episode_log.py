from __future__ import annotations

import pytest

from geoalign_rl.reporting.episode_log import EpisodeLog, merge_logs, parse_shard


def rec(seed, success=True, task="t"):
    return {"task": task, "seed": seed, "success": success, "steps": 5}


def test_append_and_resume_never_counts_twice(tmp_path):
    log = EpisodeLog(tmp_path / "e.jsonl")
    log.append(rec(0))
    log.append(rec(1, False))
    with pytest.raises(ValueError, match="count twice"):
        EpisodeLog(tmp_path / "e.jsonl").append(rec(1))
    assert [r["seed"] for r in EpisodeLog(tmp_path / "e.jsonl").records()] == [0, 1]


def test_torn_last_line_is_ignored_and_repaired(tmp_path):
    path = tmp_path / "e.jsonl"
    log = EpisodeLog(path)
    log.append(rec(0))
    with open(path, "a") as f:
        f.write('{"task": "t", "seed": 1, "succ')  # killed mid-write
    assert log.done_keys() == {("t", 0)}
    log.append(rec(1))
    assert log.done_keys() == {("t", 0), ("t", 1)}


def test_corrupt_middle_line_is_an_error(tmp_path):
    path = tmp_path / "e.jsonl"
    path.write_text('garbage\n{"task": "t", "seed": 0, "success": true}\n')
    with pytest.raises(ValueError, match="e.jsonl:1"):
        EpisodeLog(path).records()


def test_missing_fields_are_named(tmp_path):
    with pytest.raises(ValueError, match=r"lacks \['success'\]"):
        EpisodeLog(tmp_path / "e.jsonl").append({"task": "t", "seed": 0})


def test_merge_shards_exactly_once(tmp_path):
    a, b = EpisodeLog(tmp_path / "a.jsonl"), EpisodeLog(tmp_path / "b.jsonl")
    a.append(rec(0)); a.append(rec(2))
    b.append(rec(1)); b.append(rec(2))  # the same episode, the same record (e.g. a rerun shard)
    merged = merge_logs([a.path, b.path])
    assert [r["seed"] for r in merged] == [0, 1, 2]
    c = EpisodeLog(tmp_path / "c.jsonl"); c.append(rec(2, success=False))
    with pytest.raises(ValueError, match="differs"):
        merge_logs([a.path, c.path])


def test_parse_shard():
    assert parse_shard("0/2") == (0, 2)
    for bad in ("2/2", "x", "1-2"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)
