"""Deep checks of a demonstration store: every problem is reported with the episode it is in.

Checks: the manifest parses and its checksum matches; frame files exist and hold at least the
committed bytes; episodes tile the frame table in order; per-episode sha256 over its rows; the
``episode``/``step_count`` columns agree with the manifest; ``done`` is set on the last frame and
only there; actions and states are finite; images are uint8 ``[3, H, W]``, depth float32 and
finite; the recorded ``success`` flag agrees with the last frame's ``next/success`` when stored.

:func:`check_frames` runs the part of these checks that training needs (files, checksums, finite
actions and states): ``geoalign train`` refuses a store that fails them, naming the episode, rather
than training on changed frames or reaching a NaN loss.

Example:
    >>> import tempfile
    >>> [str(p) for p in validate_store(tempfile.mkdtemp())]  # doctest: +ELLIPSIS
    ['store: ... is not a demonstration store: .../manifest.json does not exist']
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import torch

from geoalign_rl import keys
from geoalign_rl.demos.store import (
    DemoStore,
    DemoStoreError,
    episode_hash,
    key_name,
    manifest_checksum,
    row_bytes,
)

__all__ = ["Problem", "check_frames", "validate_store"]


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
    if store.manifest.get("checksum") != manifest_checksum(store.manifest):
        problems.append(Problem("store", "manifest checksum mismatch (manifest.json was edited or damaged)"))
    layout = _check_layout(store)
    problems.extend(layout)
    if any(p.where == "store" for p in layout):
        return problems  # mapping the frames would read past the files
    frames = store.frames
    for e in store.episodes:
        problems.extend(_check_episode(store, frames, e))
    return problems


def check_frames(store: DemoStore, episodes: Sequence[int] | None = None) -> list[Problem]:
    """The problems that make ``store``'s frames unfit to train on: frame files shorter than the
    committed rows, and in ``episodes`` (indices; default all) rows changed since their commit
    (sha256) or non-finite actions and states."""
    problems = _check_layout(store)
    if any(p.where == "store" for p in problems):
        return problems  # mapping the frames would read past the files
    frames = store.frames
    for i in range(store.num_episodes) if episodes is None else episodes:
        e = store.episodes[i]
        ep = frames[e.start : e.stop]
        problems.extend(_check_checksum(store, ep, e) + _check_finite(store, ep, e))
    return problems


def _check_layout(store: DemoStore) -> list[Problem]:
    """Frame files present and long enough for the committed rows; episodes tiling the table.
    A problem of the ``store`` (short file, rows not covered) means the frames cannot be mapped."""
    problems = []
    for name, spec in store.schema.items():
        path = store.file_of(name)
        need = store.num_frames * row_bytes(spec)
        size = path.stat().st_size if path.is_file() else -1
        if size < need:
            problems.append(Problem("store", f"frame file {path} holds {max(size, 0)} bytes: expected {need}"))
    row = 0
    for e in store.episodes:
        if e.start != row:
            problems.append(Problem(e.name, f"starts at row {e.start}: expected {row} (episodes must be contiguous)"))
        if e.length < 1:
            problems.append(Problem(e.name, f"length={e.length}: expected at least 1"))
        row = e.start + e.length
    if row != store.num_frames:
        problems.append(Problem("store", f"episodes cover {row} frames but num_frames={store.num_frames}"))
    return problems


def _check_checksum(store: DemoStore, ep, e) -> list[Problem]:
    """The episode's rows hash to the sha256 recorded when it was committed."""
    if episode_hash({name: ep.get(tuple(name.split("/"))) for name in store.schema}) != e.sha256:
        return [Problem(e.name, "checksum mismatch: its frames changed on disk after they were committed")]
    return []


def _check_finite(store: DemoStore, ep, e) -> list[Problem]:
    """No NaN or inf in the episode's actions and states (they would make the loss NaN)."""
    out = []
    for key in (keys.ACTION, keys.STATE):
        name = key_name(key if isinstance(key, tuple) else (key,))
        if name in store.schema:
            x = ep.get(key).reshape(e.length, -1)
            bad = ~torch.isfinite(x)
            if bool(bad.any()):
                nan, inf = int(torch.isnan(x).sum()), int(torch.isinf(x).sum())
                steps = bad.any(1).nonzero().flatten().tolist()
                out.append(Problem(e.name, f"{name} has {nan} NaN and {inf} inf values, at steps {steps[:10]}"
                                           f"{'...' if len(steps) > 10 else ''}: expected finite numbers"))
    return out


def _check_episode(store: DemoStore, frames, e) -> list[Problem]:
    ep = frames[e.start : e.stop]
    out = _check_checksum(store, ep, e)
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
    out.extend(_check_finite(store, ep, e))
    for name, spec in store.schema.items():
        if name.startswith(key_name(keys.IMAGE) + "/"):
            if spec["dtype"] != "uint8" or len(spec["shape"]) != 3 or spec["shape"][0] != 3:
                out.append(Problem(e.name, f"image {name!r} is {spec['dtype']} {spec['shape']}: expected uint8 [3, H, W]"))
        if name.startswith(key_name(keys.DEPTH) + "/"):
            d = ep.get(tuple(name.split("/")))
            if spec["dtype"] != "float32" or not bool(torch.isfinite(d).all()) or bool((d < 0).any()):
                out.append(Problem(e.name, f"depth {name!r} must be finite non-negative float32 metres"))
    success_name = key_name(("next", keys.SUCCESS))
    if success_name in store.schema:
        last = bool(ep.get(("next", keys.SUCCESS))[-1].any())
        if last != e.success:
            out.append(Problem(e.name, f"manifest says success={e.success} but the last frame's next/success is {last}"))
    return out
