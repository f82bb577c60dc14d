"""The append-only evaluation log: one JSON line per finished episode.

An evaluation writes each episode's record the moment it ends (``flush`` + ``fsync``), so a crash or
Ctrl-C loses at most the episode in flight. Rerunning the same evaluation reads the log first and
skips every episode already recorded: an episode is identified by ``(task, seed)``, so it is never
counted twice. So one log must hold one evaluation: ``geoalign eval`` stores a ``provenance`` in
every record (checkpoint digest, ``replan_every``, ``max_steps``, variant, first seed) and
:func:`~geoalign_rl.evaluation.evaluate_to_log` refuses to add episodes of another one. Shards
(``--shard i/n``) write their own files in one directory, and :func:`merge_logs` unions them,
refusing two different records for the same episode.

A torn last line (the process died mid-write) is ignored on read and cut off before the next append.

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "episodes.jsonl"
    >>> log = EpisodeLog(path)
    >>> log.append({"task": "aloha/plate_front", "seed": 3, "success": True, "steps": 120})
    >>> EpisodeLog(path).done_keys()
    {('aloha/plate_front', 3)}
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["EpisodeLog", "merge_logs", "shard_of", "parse_shard", "REQUIRED_FIELDS"]

REQUIRED_FIELDS = ("task", "seed", "success")


def _key(record: dict[str, Any]) -> tuple[str, int]:
    return (str(record["task"]), int(record["seed"]))


class EpisodeLog:
    """An append-only JSON-lines file of episode records.

    Args:
        path: the log file; created (with its folder) on the first append.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def records(self) -> list[dict[str, Any]]:
        """Every complete record in file order (a torn last line is skipped)."""
        if not self.path.exists():
            return []
        out = []
        lines = self.path.read_text().split("\n")
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # the last line, torn by a crash mid-write
                    continue
                raise ValueError(f"{self.path}:{i + 1} is not a JSON record: {line[:80]!r}") from None
            out.append(record)
        return out

    def done_keys(self) -> set[tuple[str, int]]:
        """The ``(task, seed)`` of every recorded episode."""
        return {_key(r) for r in self.records()}

    def append(self, record: dict[str, Any]) -> None:
        """Appends one record durably; a record for an episode already logged is an error."""
        missing = [f for f in REQUIRED_FIELDS if f not in record]
        if missing:
            raise ValueError(f"episode record lacks {missing}: got fields {sorted(record)}")
        if _key(record) in self.done_keys():
            raise ValueError(f"episode {_key(record)} is already in {self.path}: it would count twice")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(record, sort_keys=True)
        with open(self.path, "a+b") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() > 0:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":  # a torn last line: cut it off (it was never a record)
                    f.seek(0)
                    content = f.read()
                    f.truncate(content.rfind(b"\n") + 1)
                    f.seek(0, os.SEEK_END)
            f.write(line.encode() + b"\n")
            f.flush()
            os.fsync(f.fileno())


def merge_logs(paths: Iterable[str | os.PathLike]) -> list[dict[str, Any]]:
    """Unions the records of several logs (e.g. shards), one per episode, sorted by (task, seed).

    Raises:
        ValueError: two logs hold different records for the same episode.
    """
    merged: dict[tuple[str, int], dict[str, Any]] = {}
    where: dict[tuple[str, int], Path] = {}
    for path in paths:
        for record in EpisodeLog(path).records():
            key = _key(record)
            if key in merged and merged[key] != record:
                raise ValueError(f"episode {key} differs between {where[key]} and {path}")
            merged[key], where[key] = record, Path(path)
    return [merged[k] for k in sorted(merged)]


def parse_shard(text: str) -> tuple[int, int]:
    """Parses ``"i/n"`` into ``(i, n)`` with ``0 <= i < n``.

    >>> parse_shard("1/4")
    (1, 4)
    """
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard {text!r} is invalid: expected i/n with integers, e.g. 0/2") from None
    if not 0 <= i < n:
        raise ValueError(f"--shard {text!r} is invalid: expected 0 <= i < n")
    return i, n


def shard_of(index: int, num_shards: int) -> int:
    """The shard that runs episode number ``index`` (round robin)."""
    return index % num_shards
