"""Deep checks of a demonstration store: every problem is reported with the episode it is in.

Checks: the manifest parses and its checksum matches; frame files exist and hold at least the
committed bytes; episodes tile the frame table in order; per-episode sha256 over its rows; the
``episode``/``step_count`` columns agree with the manifest; ``done`` is set on the last frame and
only there; actions and states are finite; images are uint8 ``[3, H, W]``, depth float32 and
finite; the recorded ``success`` flag agrees with the last frame's ``next/success`` when stored.

Example:
    >>> import tempfile
    >>> [str(p) for p in validate_store(tempfile.mkdtemp())]  # doctest: +ELLIPSIS
    ['store: ... is not a demonstration store: .../manifest.json does not exist']
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import torch

from geoalign_rl import keys
from geoalign_rl.demos.store import (
    DemoStore,
    DemoStoreError,
    _key_name,
    _manifest_checksum,
    _row_bytes,
    _to_bytes,
)

__all__ = ["Problem", "validate_store"]


@dataclasses.dataclass
class Problem:
    """One inconsistency: where (``store`` or an episode name) and what."""

    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


def validate_store(root: str | os.PathLike) -> list[Problem]:
    """All problems found in the store at ``root`` (an empty list means it is sound)."""
    root = Path(root)
    try:
        store = DemoStore(root, verify_manifest=False)
    except DemoStoreError as err:
        return [Problem("store", str(err))]
    problems: list[Problem] = []
    if store.manifest.get("checksum") != _manifest_checksum(store.manifest):
        problems.append(Problem("store", "manifest checksum mismatch (manifest.json was edited or damaged)"))
    # Files: present and long enough for the committed rows.
    short_files = []
    for name, spec in store.schema.items():
        path = store.file_of(name)
        need = store.num_frames * _row_bytes(spec)
        size = path.stat().st_size if path.is_file() else -1
        if size < need:
            short_files.append(name)
            problems.append(Problem("store", f"frame file {path} holds {max(size, 0)} bytes: expected {need}"))
    # Episodes tile the table.
    row = 0
    for e in store.episodes:
        if e.start != row:
            problems.append(Problem(e.name, f"starts at row {e.start}: expected {row} (episodes must be contiguous)"))
        if e.length < 1:
            problems.append(Problem(e.name, f"length={e.length}: expected at least 1"))
        row = e.start + e.length
    if row != store.num_frames:
        problems.append(Problem("store", f"episodes cover {row} frames but num_frames={store.num_frames}"))
    if short_files or row != store.num_frames:
        return problems  # mapping the frames would read past the files
    frames = store.frames
    for e in store.episodes:
        problems.extend(_check_episode(store, frames, e))
    return problems


def _check_episode(store: DemoStore, frames, e) -> list[Problem]:
    out = []
    ep = frames[e.start : e.stop]
    digest = hashlib.sha256()
    for name in sorted(store.schema):
        digest.update(name.encode())
        digest.update(_to_bytes(ep.get(tuple(name.split("/")))))
    if digest.hexdigest() != e.sha256:
        out.append(Problem(e.name, "checksum mismatch: its frames changed on disk after they were committed"))
    episode = ep.get(keys.EPISODE)
    if not bool((episode == e.index).all()):
        out.append(Problem(e.name, f"'episode' column holds {sorted(set(episode.tolist()))}: expected {e.index}"))
    steps = ep.get(keys.STEP).reshape(-1)
    if not torch.equal(steps, torch.arange(e.length)):
        out.append(Problem(e.name, "'step_count' column is not 0..length-1"))
    done = ep.get(("next", keys.DONE)).reshape(-1).bool()
    if not bool(done[-1]):
        out.append(Problem(e.name, "last frame is not marked done"))
    if bool(done[:-1].any()):
        out.append(Problem(e.name, f"done is set before the last frame at steps {done[:-1].nonzero().flatten().tolist()}"))
    for key in (keys.ACTION, keys.STATE):
        if _key_name(key if isinstance(key, tuple) else (key,)) in store.schema:
            x = ep.get(key)
            if not bool(torch.isfinite(x).all()):
                out.append(Problem(e.name, f"{key!r} has non-finite values"))
    for name, spec in store.schema.items():
        if name.startswith(_key_name(keys.IMAGE) + "/"):
            if spec["dtype"] != "uint8" or len(spec["shape"]) != 3 or spec["shape"][0] != 3:
                out.append(Problem(e.name, f"image {name!r} is {spec['dtype']} {spec['shape']}: expected uint8 [3, H, W]"))
        if name.startswith(_key_name(keys.DEPTH) + "/"):
            d = ep.get(tuple(name.split("/")))
            if spec["dtype"] != "float32" or not bool(torch.isfinite(d).all()) or bool((d < 0).any()):
                out.append(Problem(e.name, f"depth {name!r} must be finite non-negative float32 metres"))
    success_name = _key_name(("next", keys.SUCCESS))
    if success_name in store.schema:
        last = bool(ep.get(("next", keys.SUCCESS))[-1].any())
        if last != e.success:
            out.append(Problem(e.name, f"manifest says success={e.success} but the last frame's next/success is {last}"))
    return out
