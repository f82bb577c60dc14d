"""Resumable dataset writing: frames go to disk shard by shard, and the finished shards become one dataset.

A long render (tens of thousands of frames) must survive being killed. :class:`ShardedRGBDWriter`
writes into ``.NAME.partial`` beside the dataset ``NAME`` (one writer at a time: it is locked)::

    .NAME.partial/
      signature.json    what the shards are made from (the render config): a rerun must match it
      shard_00000/      rgb.npy, depth.npy, ... of a few whole episodes, and shard.json
      shard_00001/      (each shard directory is written atomically: it is complete or absent)

A rerun of the same command finds the finished shards (:meth:`ShardedRGBDWriter.has_shard`) and
renders only the others; a rerun with another signature is refused, naming what differs. When all
shards are there, :meth:`ShardedRGBDWriter.finish` copies them, shard by shard through memory-mapped
files, into one ``geoalign-rgbd/1`` directory (:mod:`~geoalign_rl.geometry.dataset`), renames it
to ``NAME`` and removes the partial directory, so ``NAME`` is always either absent or whole and
reads exactly like a dataset written in one go (by :class:`~geoalign_rl.geometry.dataset.RGBDWriter`,
the feature cache, post-training).

Example:
    >>> import numpy as np, tempfile
    >>> from geoalign_rl.geometry.dataset import FrameBuffer
    >>> out = tempfile.mkdtemp() + "/ds"
    >>> with ShardedRGBDWriter(out, source="example", signature={"seed": 0}) as writer:
    ...     for k in range(2):
    ...         frames = FrameBuffer()
    ...         for ep in (2 * k, 2 * k + 1):
    ...             frames.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), episode=ep)
    ...         writer.write_shard(k, frames, [{"episode": 2 * k}, {"episode": 2 * k + 1}])
    ...     ds = writer.finish(num_shards=2, held_out=[3])
    >>> len(ds), ds.splits["test_objects"], ds.meta["episode_info"][3]
    (4, [3], {'episode': 3})
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from geoalign_rl.atomic import atomic_dir, atomic_write_text, partial_dir
from geoalign_rl.geometry.dataset import FrameBuffer, RGBDDataset, dataset_meta, make_splits
from geoalign_rl.progress import get_logger
from geoalign_rl.run_lock import run_lock

__all__ = ["ShardedRGBDWriter", "shard_name"]

SIGNATURE = "signature.json"
SHARD_META = "shard.json"
ASSEMBLY = "assembled"  # in the partial directory: the dataset being assembled from the shards
log = get_logger(__name__)


def shard_name(k: int) -> str:
    """The directory name of shard ``k`` (``shard_00003``)."""
    return f"shard_{k:05d}"


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    """``key: old -> new`` for each leaf where two JSON values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new)) for d in _differences(old.get(k), new.get(k), f"{prefix}{k}.")]
    return [] if old == new else [f"{prefix[:-1] or 'value'}: {old!r} -> {new!r}"]


class ShardedRGBDWriter:
    """Writes a dataset shard by shard into its partial directory; a ``with`` block holds its lock.

    Args:
        out: the dataset directory to write (must not exist).
        source: the dataset's ``source`` (meta.json).
        signature: a JSON-serializable description of what the shards are made from; a partial
            directory left by a run with another signature is refused.
    """

    def __init__(self, out: str | os.PathLike, source: str, signature: dict[str, Any]):
        self.out = Path(out)
        self.partial = partial_dir(self.out)
        self.source = source
        self.signature = json.loads(json.dumps(signature))
        self._lock = None

    def __enter__(self) -> ShardedRGBDWriter:
        if self.out.exists():
            raise FileExistsError(f"dataset directory {str(self.out)!r} already exists: choose a new --out or remove it")
        self._lock = run_lock(self.partial)
        self._lock.__enter__()
        try:
            self._check_signature()
            for stale in self.partial.glob(".*.tmp"):  # shards a killed run was writing
                shutil.rmtree(stale, ignore_errors=True)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._lock is not None:
            lock, self._lock = self._lock, None
            lock.__exit__(None, None, None)

    def _check_signature(self) -> None:
        path = self.partial / SIGNATURE
        if path.is_file():
            recorded = json.loads(path.read_text())
            if recorded != self.signature:
                diff = "; ".join(_differences(recorded, self.signature)[:5])
                raise ValueError(f"{str(self.partial)!r} holds shards of another render ({diff}): rerun with the same "
                                 f"options to resume it, or remove {str(self.partial)!r} to start over")
            log.info("resuming %s: %d shards already written", self.out, len(self.finished_shards()))
        else:
            atomic_write_text(path, json.dumps(self.signature, indent=1))

    def finished_shards(self) -> list[int]:
        """Indices of the shards on disk."""
        return sorted(int(p.name.split("_")[1]) for p in self.partial.glob("shard_*") if (p / SHARD_META).is_file())

    def has_shard(self, k: int) -> bool:
        """Whether shard ``k`` is on disk (complete)."""
        return (self.partial / shard_name(k) / SHARD_META).is_file()

    def write_shard(self, k: int, frames: FrameBuffer, episodes: list[dict[str, Any]]) -> None:
        """Writes ``frames`` as shard ``k`` (atomically); ``episodes`` describes each of its episodes,
        in order (``meta["episode_info"]`` of the dataset)."""
        if self._lock is None:
            raise RuntimeError("write_shard needs the writer's `with` block (it holds the lock)")
        if len(frames) == 0:
            raise ValueError(f"shard {k} has no frames: expected at least one")
        if len(episodes) != len(frames.episodes):
            raise ValueError(f"shard {k} has {len(frames.episodes)} episodes but {len(episodes)} descriptions: expected one each")
        arrays = frames.arrays()
        info = {"frames": len(frames), "cameras": frames.cameras, "episodes": frames.episodes, "episode_info": episodes,
                "height": int(arrays["rgb"].shape[1]), "width": int(arrays["rgb"].shape[2]), "arrays": sorted(arrays)}
        with atomic_dir(self.partial / shard_name(k)) as tmp:
            for name, arr in arrays.items():
                np.save(tmp / f"{name}.npy", arr)
            (tmp / SHARD_META).write_text(json.dumps(info, indent=1))

    def finish(self, num_shards: int, held_out: list[int] | tuple[int, ...] = (), seed: int = 42,
               extra_meta: dict[str, Any] | None = None) -> RGBDDataset:
        """Assembles shards ``0 .. num_shards - 1`` into the dataset and opens it; the episodes
        ``held_out`` form its ``test_objects`` split."""
        missing = [k for k in range(num_shards) if not self.has_shard(k)]
        if missing:
            raise RuntimeError(f"shards {missing[:5]} of {str(self.partial)!r} are missing: render them first")
        shards = [self.partial / shard_name(k) for k in range(num_shards)]
        infos = [json.loads((s / SHARD_META).read_text()) for s in shards]
        names = set(infos[0]["arrays"])
        for s, info in zip(shards, infos):
            if set(info["arrays"]) != names or (info["height"], info["width"]) != (infos[0]["height"], infos[0]["width"]):
                raise ValueError(f"shard {str(s)!r} holds {info['arrays']} at {info['height']}x{info['width']}: expected "
                                 f"{sorted(names)} at {infos[0]['height']}x{infos[0]['width']} like the first shard")
        cameras = list(dict.fromkeys(c for info in infos for c in info["cameras"]))
        episodes = sorted({e for info in infos for e in info["episodes"]})
        remap = {e: i for i, e in enumerate(episodes)}
        episode_info = [None] * len(episodes)
        for info in infos:
            for e, desc in zip(info["episodes"], info["episode_info"]):
                episode_info[remap[e]] = desc
        total = sum(info["frames"] for info in infos)
        target = self.partial / ASSEMBLY
        shutil.rmtree(target, ignore_errors=True)  # an assembly a killed run left half done
        target.mkdir()
        first = {name: np.load(shards[0] / f"{name}.npy", mmap_mode="r") for name in names}
        out = {name: np.lib.format.open_memmap(target / f"{name}.npy", mode="w+", dtype=a.dtype, shape=(total, *a.shape[1:]))
               for name, a in first.items()}  # fmt: skip
        del first
        start = 0
        for s, info in zip(shards, infos):
            n = info["frames"]
            for name in names:
                part = np.load(s / f"{name}.npy", mmap_mode="r")
                if name == "episode":
                    part = np.array([remap[int(e)] for e in part], np.int32)
                elif name == "camera":  # shard camera index -> dataset camera index
                    part = np.array([cameras.index(c) for c in info["cameras"]], np.int16)[np.asarray(part)]
                out[name][start : start + n] = part
            start += n
        for arr in out.values():
            arr.flush()
        del out
        splits = make_splits(len(episodes), [remap[e] for e in held_out if e in remap], seed)
        meta = dataset_meta(self.source, infos[0]["height"], infos[0]["width"], total, len(episodes), cameras,
                            "raw_depth" in names, "classes" in names, splits, seed,
                            {**(extra_meta or {}), "episode_info": episode_info, "shards": num_shards})
        (target / "meta.json").write_text(json.dumps(meta, indent=1))
        os.replace(target, self.out)
        shutil.rmtree(self.partial, ignore_errors=True)  # the lock file goes with it; the lock is held until __exit__
        return RGBDDataset(self.out)
