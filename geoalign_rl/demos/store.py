"""The demonstration store: one consolidated, memory-mapped frame table with atomic episode commits.

On-disk format (``FORMAT`` = ``"geoalign-demos"``, ``VERSION`` = 1)::

    DIR/
      manifest.json          # the commit point (replaced atomically after every episode)
      frames/                # one raw C-order little-endian file per tensor leaf, one row per frame
        observation/image/<camera>.bin      uint8   [N, 3, H, W]
        observation/depth/<camera>.bin      float32 [N, H, W]   (metres)
        observation/state.bin               float32 [N, state_dim]
        action.bin                          float32 [N, action_dim]
        next/{reward,done,terminated,truncated,success}.bin   [N, 1]
        episode.bin                         int64   [N]        (which episode a frame belongs to)
        step_count.bin                      int64   [N, 1]     (step inside its episode)
      .lock                  # held (flock) by the one writer

Frame ``t`` of an episode holds the observation before action ``t``, the action, and the outcome of
that step under ``next`` (TorchRL's transition layout, without the next observation). Episodes are
contiguous row ranges, in commit order. ``manifest.json`` holds the schema (key -> dtype, per-frame
shape), the committed frame count, one record per episode (name, task, seed, success, length, first
row, instruction, sha256 of its rows), every expert attempt (task, seed, success, reason: a resumed collection
skips seeds already tried and the expert's success rate stays honest), free-form collection
metadata, and a ``checksum``: sha256 of the canonical JSON of all of the above.

Why one consolidated table rather than one directory per episode: TorchRL's storages index one
tensor per key, so a single table *is* a :class:`~torchrl.data.TensorStorage` (zero copy, memory
mapped through :class:`~tensordict.MemoryMappedTensor`) that :class:`~torchrl.data.SliceSampler`
slices by ``episode``; per-episode directories would have to be concatenated (copied) first.

Commit protocol (an interrupted collection keeps every finished episode and resumes): the writer
truncates each frame file to the committed row count (dropping the tail of an episode that was
being written when the process died), appends the new episode's rows, ``fsync``s, then writes the
new manifest to a temporary file and ``os.replace``s it. Nothing past the manifest's row count is
ever read.

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> def episode(T):
    ...     return TensorDict({keys.STATE: torch.randn(T, 4), keys.ACTION: torch.randn(T, 2),
    ...         keys.image_key("cam"): torch.zeros(T, 3, 8, 8, dtype=torch.uint8),
    ...         ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}, batch_size=[T])
    >>> root = tempfile.mkdtemp()
    >>> with DemoWriter(root) as writer:
    ...     writer.add_episode(episode(5), task="toy", seed=0, success=True, instruction="go").name
    'episode_000000'
    >>> store = DemoStore(root)
    >>> store.num_episodes, store.num_frames, store.frames[keys.image_key("cam")].shape
    (1, 5, torch.Size([5, 3, 8, 8]))
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text

__all__ = [
    "DemoStore", "DemoWriter", "EpisodeInfo", "DemoStoreError", "FORMAT", "VERSION",
    # the format's pieces, shared with demos.stats and demos.validate
    "key_name", "episode_hash", "row_bytes", "manifest_checksum",
]

FORMAT = "geoalign-demos"
VERSION = 1
MANIFEST = "manifest.json"
FRAMES = "frames"

# dtypes a store may hold (name in the manifest <-> torch dtype)
_DTYPES = {
    "uint8": torch.uint8,
    "bool": torch.bool,
    "int16": torch.int16,
    "int32": torch.int32,
    "int64": torch.int64,
    "float16": torch.float16,
    "float32": torch.float32,
    "float64": torch.float64,
}
_DTYPE_NAMES = {v: k for k, v in _DTYPES.items()}
# keys the writer adds itself: a frame table must not bring its own
_WRITER_KEYS = (keys.EPISODE, keys.STEP)
# keys every episode must have
_REQUIRED = (keys.ACTION, ("next", keys.DONE))


class DemoStoreError(RuntimeError):
    """A store is missing, corrupt, or does not match what is written into it."""


@dataclasses.dataclass
class EpisodeInfo:
    """Per-episode metadata, as recorded in the manifest."""

    name: str  # "episode_000003": its index in commit order
    index: int  # position in the store (the value of keys.EPISODE on its frames)
    task: str  # task id, e.g. "maniskill/PickCube-v1"
    seed: int  # the seed the episode was reset with
    success: bool  # the task's success condition held at the end
    length: int  # number of frames (= actions)
    start: int  # first row in the frame table
    instruction: str  # language instruction
    sha256: str  # checksum of the episode's rows, all keys in sorted order
    extra: dict = dataclasses.field(default_factory=dict)  # e.g. source file, expert, control mode

    @property
    def stop(self) -> int:
        """One past the last row."""
        return self.start + self.length


def key_name(key: tuple[str, ...]) -> str:
    """The column name of a nested TensorDict key: its parts joined by ``/``."""
    return "/".join(key)


def _key_tuple(name: str) -> tuple[str, ...]:
    return tuple(name.split("/"))


def _leaves(td: TensorDictBase) -> dict[str, torch.Tensor]:
    """Tensor leaves of ``td`` by slash-joined key (non-tensor entries are not frame data)."""
    out = {}
    for key in td.keys(include_nested=True, leaves_only=True):
        value = td.get(key)
        if not isinstance(value, torch.Tensor):
            continue
        out[key_name(key if isinstance(key, tuple) else (key,))] = value
    return out


def episode_hash(columns: dict[str, torch.Tensor]) -> str:
    """The sha256 an episode is stored with: over its column names and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(columns):
        digest.update(name.encode())
        digest.update(_to_bytes(columns[name]))
    return digest.hexdigest()


def _to_bytes(tensor: torch.Tensor) -> bytes:
    return tensor.detach().cpu().contiguous().numpy().tobytes()


def row_bytes(spec: dict) -> int:
    """Bytes of one frame of a column with schema entry ``spec`` (``shape``, ``dtype``)."""
    return int(np.prod(spec["shape"], dtype=np.int64)) * torch.empty((), dtype=_DTYPES[spec["dtype"]]).element_size()


def manifest_checksum(manifest: dict) -> str:
    """The sha256 of ``manifest`` without its own ``checksum`` entry."""
    body = {k: v for k, v in manifest.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _read_manifest(root: Path) -> dict:
    path = root / MANIFEST
    if not path.is_file():
        raise DemoStoreError(f"{root} is not a demonstration store: {path} does not exist")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DemoStoreError(f"{path} is not valid JSON ({err})") from None
    if manifest.get("format") != FORMAT:
        raise DemoStoreError(f"{path} has format={manifest.get('format')!r}: expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise DemoStoreError(f"{path} has version={manifest.get('version')!r}: expected {VERSION}")
    return manifest


class DemoStore:
    """Read access to a store written by :class:`DemoWriter` (see the module docstring).

    Args:
        root: the store directory.
        verify_manifest: check the manifest's checksum on open (``validate`` does the deep checks).
    """

    def __init__(self, root: str | os.PathLike, verify_manifest: bool = True) -> None:
        self.root = Path(root)
        self.manifest = _read_manifest(self.root)
        if verify_manifest and self.manifest.get("checksum") != manifest_checksum(self.manifest):
            raise DemoStoreError(
                f"{self.root / MANIFEST} checksum mismatch: the manifest was edited or damaged "
                "(run `geoalign demos validate` for details)"
            )
        self.episodes = [EpisodeInfo(**e) for e in self.manifest["episodes"]]
        self._frames: TensorDict | None = None

    # -- metadata ---------------------------------------------------------------------------
    @property
    def schema(self) -> dict[str, dict]:
        """Slash-joined key -> ``{"dtype": name, "shape": per-frame shape}``."""
        return self.manifest["schema"]

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(self.manifest["num_frames"])

    @property
    def num_successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def attempts(self) -> list[dict]:
        """Every expert attempt recorded by collection: ``{"task", "seed", "success", "reason"}``."""
        return list(self.manifest.get("attempts", []))

    @property
    def cameras(self) -> list[str]:
        """Camera names that have an RGB image in the store."""
        prefix = key_name(keys.IMAGE) + "/"
        return sorted(k[len(prefix):] for k in self.schema if k.startswith(prefix))

    def file_of(self, name: str) -> Path:
        """The frame file of slash-joined key ``name``."""
        return self.root / FRAMES / f"{name}.bin"

    def episode_info(self, episode: int | str) -> EpisodeInfo:
        """The record of episode ``episode`` (its index or its name)."""
        if isinstance(episode, str):
            for info in self.episodes:
                if info.name == episode:
                    return info
            raise KeyError(f"no episode named {episode!r} in {self.root}: expected one of "
                           f"{[e.name for e in self.episodes][:5]}...")
        if not 0 <= episode < self.num_episodes:
            raise IndexError(f"episode={episode} is out of range: the store has {self.num_episodes}")
        return self.episodes[episode]

    # -- frames -----------------------------------------------------------------------------
    @property
    def frames(self) -> TensorDict:
        """All committed frames as one memory-mapped TensorDict ``[num_frames]`` (nothing is read yet)."""
        if self._frames is None:
            self._frames = self._map_frames()
        return self._frames

    def _map_frames(self) -> TensorDict:
        n = self.num_frames
        td = TensorDict(batch_size=[n])
        for name, spec in self.schema.items():
            path = self.file_of(name)
            need = n * row_bytes(spec)
            size = path.stat().st_size if path.is_file() else -1
            if size < need:
                raise DemoStoreError(
                    f"frame file {path} holds {max(size, 0)} bytes: expected at least {need} for "
                    f"{n} frames (run `geoalign demos validate {self.root}`)"
                )
            shape = (n, *spec["shape"])
            if n == 0:
                tensor = torch.empty(shape, dtype=_DTYPES[spec["dtype"]])
            else:
                tensor = MemoryMappedTensor.from_filename(path, dtype=_DTYPES[spec["dtype"]], shape=shape)
            td.set(_key_tuple(name), tensor)
        return td

    def episode(self, episode: int | str) -> TensorDict:
        """Frames of one episode ``[length]`` (a memory-mapped view) with its instruction attached."""
        info = self.episode_info(episode)
        td = self.frames[info.start : info.stop]
        td.set_non_tensor(keys.INSTRUCTION, info.instruction)
        return td

    def __iter__(self) -> Iterator[TensorDict]:
        for i in range(self.num_episodes):
            yield self.episode(i)

    def __len__(self) -> int:
        return self.num_episodes

    # -- TorchRL views ----------------------------------------------------------------------
    def storage(self):
        """The frame table as a TorchRL :class:`~torchrl.data.TensorStorage` (zero copy)."""
        from torchrl.data import TensorStorage

        if self.num_frames == 0:
            raise DemoStoreError(f"{self.root} has no frames yet: collect or import demonstrations first")
        return TensorStorage(self.frames, max_size=self.num_frames)

    def replay_buffer(self, batch_size: int, slice_len: int = 16, strict_length: bool = False, **sampler_kwargs):
        """A :class:`~torchrl.data.TensorDictReplayBuffer` that samples episode slices of ``slice_len``.

        Uses :class:`~torchrl.data.SliceSampler` with ``traj_key=keys.EPISODE``; a sample is flat
        ``[batch_size]`` (``batch_size // slice_len`` slices). For chunked action targets at one
        observation per sample, use :class:`geoalign_rl.demos.ActionChunkSampler` instead.
        """
        from torchrl.data import SliceSampler, TensorDictReplayBuffer

        sampler = SliceSampler(
            slice_len=slice_len, traj_key=keys.EPISODE, strict_length=strict_length, cache_values=True, **sampler_kwargs
        )
        return TensorDictReplayBuffer(storage=self.storage(), sampler=sampler, batch_size=batch_size)

    def __repr__(self) -> str:
        return (f"DemoStore({str(self.root)!r}, episodes={self.num_episodes}, successes={self.num_successes}, "
                f"frames={self.num_frames}, cameras={self.cameras})")


class DemoWriter:
    """Appends episodes to a store, creating it or resuming it (see the module docstring).

    One writer per store at a time (an exclusive ``flock`` on ``DIR/.lock``). Use as a context
    manager, or call :meth:`close`.

    Args:
        root: the store directory (created if missing).
        metadata: free-form collection metadata merged into the manifest's ``collection`` entry.
    """

    def __init__(self, root: str | os.PathLike, metadata: dict[str, Any] | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.root / ".lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise DemoStoreError(f"{self.root} is being written by another process (lock {self.root / '.lock'})") from None
        if (self.root / MANIFEST).exists():
            try:
                self.manifest = _read_manifest(self.root)
                if self.manifest.get("checksum") != manifest_checksum(self.manifest):
                    raise DemoStoreError(f"{self.root / MANIFEST} checksum mismatch: refusing to append to a damaged store")
                self._truncate_uncommitted()
            except BaseException:
                self.close()
                raise
        else:
            self.manifest = {
                "format": FORMAT,
                "version": VERSION,
                "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "schema": {},
                "num_frames": 0,
                "episodes": [],
                "attempts": [],
                "collection": {},
            }
        if metadata:
            self.manifest["collection"].update(metadata)
            self._commit()

    # -- state ------------------------------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        return len(self.manifest["episodes"])

    @property
    def episodes(self) -> list[EpisodeInfo]:
        return [EpisodeInfo(**e) for e in self.manifest["episodes"]]

    def attempted_seeds(self, task: str | None = None) -> set[int]:
        """Seeds already tried (committed episodes and recorded failed attempts), of ``task`` if given."""
        attempts = [a for a in self.manifest["attempts"] if task is None or a.get("task") == task]
        episodes = [e for e in self.manifest["episodes"] if task is None or e["task"] == task]
        return {int(a["seed"]) for a in attempts} | {int(e["seed"]) for e in episodes}

    # -- writing ----------------------------------------------------------------------------
    def add_episode(
        self,
        frames: TensorDictBase,
        *,
        task: str,
        seed: int,
        success: bool,
        instruction: str,
        extra: dict[str, Any] | None = None,
        record_attempt: bool = True,
    ) -> EpisodeInfo:
        """Commits one episode ``frames`` (batch ``[T]``); returns its record once it is durable."""
        if frames.batch_dims != 1 or frames.batch_size[0] < 1:
            raise DemoStoreError(f"an episode must have batch size [T] with T >= 1: got {list(frames.batch_size)}")
        length = int(frames.batch_size[0])
        columns = _leaves(frames)
        for key in _WRITER_KEYS:
            columns.pop(key_name(key if isinstance(key, tuple) else (key,)), None)
        index = self.num_episodes
        columns[keys.EPISODE] = torch.full((length,), index, dtype=torch.int64)
        columns[keys.STEP] = torch.arange(length, dtype=torch.int64).unsqueeze(-1)
        schema = self._check_schema(columns)
        start = int(self.manifest["num_frames"])
        for name, tensor in columns.items():
            self._append(name, tensor, schema[name], start)
        info = EpisodeInfo(
            name=f"episode_{index:06d}",
            index=index,
            task=str(task),
            seed=int(seed),
            success=bool(success),
            length=length,
            start=start,
            instruction=str(instruction),
            sha256=episode_hash(columns),
            extra=dict(extra or {}),
        )
        self.manifest["schema"] = schema
        self.manifest["episodes"].append(dataclasses.asdict(info))
        self.manifest["num_frames"] = start + length
        if record_attempt:
            self.manifest["attempts"].append({"task": str(task), "seed": int(seed), "success": bool(success), "reason": ""})
        self._commit()
        return info

    def record_attempt(self, task: str, seed: int, success: bool, reason: str = "") -> None:
        """Records an expert attempt that produced no episode (e.g. a failed plan), durably."""
        self.manifest["attempts"].append({"task": str(task), "seed": int(seed), "success": bool(success),
                                          "reason": str(reason)})
        self._commit()

    def _check_schema(self, columns: dict[str, torch.Tensor]) -> dict[str, dict]:
        for key in _REQUIRED:
            if key_name(key if isinstance(key, tuple) else (key,)) not in columns:
                raise DemoStoreError(f"an episode needs the key {key!r}: got {sorted(columns)}")
        schema = {}
        for name, tensor in columns.items():
            if tensor.dtype not in _DTYPE_NAMES:
                raise DemoStoreError(f"key {name!r} has dtype {tensor.dtype}: expected one of {sorted(_DTYPES)}")
            schema[name] = {"dtype": _DTYPE_NAMES[tensor.dtype], "shape": list(tensor.shape[1:])}
            if name.startswith(key_name(keys.IMAGE) + "/") and tensor.dtype != torch.uint8:
                raise DemoStoreError(f"image {name!r} has dtype {tensor.dtype}: expected torch.uint8 [3, H, W]")
            if name.startswith(key_name(keys.DEPTH) + "/") and tensor.dtype != torch.float32:
                raise DemoStoreError(f"depth {name!r} has dtype {tensor.dtype}: expected torch.float32 metres")
        old = self.manifest["schema"]
        if old and old != schema:
            diff = sorted(k for k in set(old) | set(schema) if old.get(k) != schema.get(k))
            raise DemoStoreError(
                f"episode does not match the store's schema at {diff}: store has "
                f"{ {k: old.get(k) for k in diff} }, episode has { {k: schema.get(k) for k in diff} }"
            )
        return schema

    def _append(self, name: str, tensor: torch.Tensor, spec: dict, start_row: int) -> None:
        path = self.root / FRAMES / f"{name}.bin"
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab") as f:
            pass
        with open(path, "r+b") as f:
            f.truncate(start_row * row_bytes(spec))
            f.seek(0, os.SEEK_END)
            f.write(_to_bytes(tensor))
            f.flush()
            os.fsync(f.fileno())

    def _truncate_uncommitted(self) -> None:
        """Drops rows past the committed count (an episode interrupted mid-write)."""
        n = int(self.manifest["num_frames"])
        for name, spec in self.manifest["schema"].items():
            path = self.root / FRAMES / f"{name}.bin"
            need = n * row_bytes(spec)
            size = path.stat().st_size if path.is_file() else -1
            if size < need:
                raise DemoStoreError(f"{path} holds {max(size, 0)} bytes, fewer than the {need} committed: the store is damaged")
            if size > need:
                with open(path, "r+b") as f:
                    f.truncate(need)

    def _commit(self) -> None:
        self.manifest["checksum"] = manifest_checksum(self.manifest)
        atomic_write_text(self.root / MANIFEST, json.dumps(self.manifest, indent=1), fsync=True)

    def close(self) -> None:
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    def __enter__(self) -> "DemoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
