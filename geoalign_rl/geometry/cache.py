"""A memory-mapped cache of GEP features, so frozen-encoder policy training skips the encoder.

The GEP encoder is frozen during policy training, so its features of a demonstration dataset never
change: :func:`build_feature_cache` runs :meth:`GEPEncoder.features` once over every frame and writes::

    CACHE/
      features.npy   float16 [N, V, 96, h, w]   (np.load(..., mmap_mode="r"))
      meta.json      format, frames, views, cameras, grid, image_size, checkpoint (path + sha256), dtype

``float16`` halves the disk and page-cache footprint (GEP features are small-magnitude LayerNorm
outputs through two linear layers; the round-off is reported by the tests). :class:`GEPFeatureCache`
reads it back as float32 tensors and refuses a cache whose image size or checkpoint differ from the
encoder it stands in for.

The cache is built in ``.CACHE.partial`` next to ``CACHE`` (one writer at a time: it is locked) and
renamed to ``CACHE`` when complete, so ``CACHE`` is either absent or whole. After each batch of
frames the features are flushed and ``progress.json`` records how many frames are done, together
with what they were computed from (the encoder's config and weights, the images' shape and first
and last frames): a build that was killed or failed resumes from there when run again with the same
inputs, and starts over when they differ.

Images come from a ``uint8`` array ``[N, V, 3, H, W]`` (or ``[N, V, H, W, 3]``) or from a memory-mapped
TensorDict (a demonstration store) holding ``keys.IMAGE`` with one ``[..., 3, H, W]`` entry per camera.

Example:
    >>> import tempfile, torch
    >>> from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder
    >>> enc = GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32"))
    >>> images = torch.randint(0, 256, (3, 2, 3, 28, 28), dtype=torch.uint8)
    >>> cache = build_feature_cache(enc, images, tempfile.mkdtemp() + "/cache", batch_size=2)
    >>> len(cache), tuple(cache[0:2].shape)
    (3, (2, 2, 96, 4, 4))
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text, partial_dir
from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder
from geoalign_rl.progress import get_logger, progress
from geoalign_rl.run_dir import file_sha256
from geoalign_rl.run_lock import run_lock

__all__ = ["build_feature_cache", "GEPFeatureCache", "images_from_tensordict", "partial_dir", "CACHE_FORMAT"]

CACHE_FORMAT = "geoalign-gep-cache/1"
PROGRESS = "progress.json"  # in the partial directory: frames done and what they were computed from

log = get_logger(__name__)


class _StackedViews:
    """``[N, V, 3, H, W]`` view over per-camera ``[N, 3, H, W]`` tensors, stacked only per slice."""

    def __init__(self, per_camera: list[torch.Tensor]):
        self.per_camera = per_camera
        self.shape = (per_camera[0].shape[0], len(per_camera), *per_camera[0].shape[1:])
        self.ndim = 5

    def __getitem__(self, idx) -> torch.Tensor:
        return torch.stack([t[idx] for t in self.per_camera], dim=1)  # [n, V, 3, H, W]


def images_from_tensordict(path: str | os.PathLike, cameras: list[str] | None = None) -> tuple[_StackedViews, list[str]]:
    """Images ``[N, V, 3, H, W]`` from a demonstration store (``geoalign demos collect``) or a memmapped
    TensorDict, read per slice (never all in memory). Frame ``i`` is the store's row ``i``."""
    from tensordict import TensorDict

    from geoalign_rl.demos.store import MANIFEST, DemoStore

    if (Path(path) / MANIFEST).is_file():
        td = DemoStore(path).frames
    else:
        td = TensorDict.load_memmap(str(path))
    if keys.IMAGE not in td.keys(include_nested=True):
        raise KeyError(f"{str(path)!r} has no {keys.IMAGE} entry: expected a demonstration store with camera images")
    image_td = td.get(keys.IMAGE)
    available = sorted(image_td.keys())
    cameras = cameras or available
    missing = [c for c in cameras if c not in available]
    if missing:
        raise KeyError(f"cameras {missing} are not in {str(path)!r}: expected some of {available}")
    per_cam = [image_td.get(c) for c in cameras]
    per_cam = [t.reshape(-1, *t.shape[-3:]) for t in per_cam]  # [N, 3, H, W] each
    return _StackedViews(per_cam), cameras


def _weights_sha256(module: torch.nn.Module) -> str:
    """SHA-256 of ``module``'s state dict (names, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        t = tensor.detach().to("cpu").contiguous().reshape(-1)
        h.update(f"{name}:{t.dtype}:{tuple(tensor.shape)};".encode())
        h.update(t.view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _images_fingerprint(images, n: int) -> str:
    """SHA-256 of the first and last frames (cheap: a resumed build must read the same images)."""
    h = hashlib.sha256()
    for i in sorted({0, n - 1}):
        h.update(np.ascontiguousarray(np.asarray(images[i : i + 1])).tobytes())
    return h.hexdigest()


def build_feature_cache(
    encoder: GEPEncoder,
    images: torch.Tensor | np.ndarray | _StackedViews,
    out: str | os.PathLike,
    batch_size: int = 8,
    cameras: list[str] | None = None,
) -> GEPFeatureCache:
    """Runs ``encoder.features`` over ``images`` ``[N, V, 3, H, W]`` uint8 and writes the cache ``out``.

    Resumes the partial build of an earlier call with the same encoder and images (see the module
    docstring); ``RunLockedError`` when another process is building ``out``.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"cache directory {str(out)!r} already exists: choose a new --out or remove it")
    if images.ndim != 5:
        raise ValueError(f"images of shape {tuple(images.shape)} are invalid: expected [N, V, 3, H, W] or [N, V, H, W, 3]")
    channels_last = images.shape[-1] == 3 and images.shape[2] != 3
    N, V = images.shape[:2]
    h, w = encoder.grid_size
    ckpt = encoder.config.checkpoint
    meta = {
        "format": CACHE_FORMAT,
        "frames": int(N),
        "views": int(V),
        "cameras": cameras,
        "grid": [h, w],
        "channels": 96,
        "dtype": "float16",
        "image_size": encoder.config.image_size,
        "checkpoint": ckpt,
        "checkpoint_sha256": file_sha256(ckpt) if ckpt else None,
    }
    source = {
        "meta": meta,
        "encoder": encoder.config.to_dict(),
        "weights_sha256": _weights_sha256(encoder),
        "images": {"shape": [int(d) for d in images.shape], "fingerprint": _images_fingerprint(images, N)},
    }
    tmp = partial_dir(out)
    with run_lock(tmp):  # creates tmp; one writer
        if out.exists():  # finished by another process before this one took the lock
            raise FileExistsError(f"cache directory {str(out)!r} already exists: choose a new --out or remove it")
        done = _resumable_frames(tmp, source)
        shape = (N, V, 96, h, w)
        if done is None:
            for leftover in (tmp / "features.npy", tmp / PROGRESS, tmp / "meta.json"):
                leftover.unlink(missing_ok=True)
            feats = np.lib.format.open_memmap(tmp / "features.npy", mode="w+", dtype=np.float16, shape=shape)
            done = 0
        else:
            feats = np.load(tmp / "features.npy", mmap_mode="r+")
            log.info("resuming the GEP cache %s at frame %d of %d", out, done, N)
        encoder.eval()
        starts = range(done, N, batch_size)
        for start in progress(starts, desc="gep cache", total=len(starts)):
            chunk = images[start : start + batch_size]
            batch = chunk if isinstance(chunk, torch.Tensor) else torch.from_numpy(np.array(chunk))  # a writable copy of a read-only mmap slice
            if channels_last:
                batch = batch.permute(0, 1, 4, 2, 3)
            feats[start : start + batch.shape[0]] = encoder.features(batch).cpu().numpy().astype(np.float16)
            feats.flush()  # the frames are on disk before progress.json says so
            atomic_write_text(tmp / PROGRESS, json.dumps({**source, "frames_done": start + batch.shape[0]}))
        feats.flush()
        del feats
        atomic_write_text(tmp / "meta.json", json.dumps(meta, indent=1))
        (tmp / PROGRESS).unlink()
        os.replace(tmp, out)
        (out / ".lock").unlink(missing_ok=True)  # run_lock's file, renamed with the directory
    return GEPFeatureCache(out)


def _resumable_frames(tmp: Path, source: dict) -> int | None:
    """Frames already done in the partial build ``tmp`` when it was computed from ``source``, else ``None``."""
    try:
        recorded = json.loads((tmp / PROGRESS).read_text())
        feats = np.load(tmp / "features.npy", mmap_mode="r")
    except (OSError, ValueError):  # no partial build, or one killed before its first batch
        return None
    frames_done = recorded.pop("frames_done", None)
    expected_shape = (source["meta"]["frames"], source["meta"]["views"], 96, *source["meta"]["grid"])
    if recorded != json.loads(json.dumps(source)) or feats.shape != expected_shape or feats.dtype != np.float16:
        log.warning("discarding the partial GEP cache %s: it was computed from other images or another encoder", tmp)
        return None
    return int(frames_done)


class GEPFeatureCache:
    """A feature cache, memory-mapped. ``cache[i]`` -> float32 tensor ``[..., V, 96, h, w]``."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{str(self.path)!r} is not a GEP feature cache: expected {str(meta_path)!r} (make one with `geoalign geometry cache`)")
        self.meta = json.loads(meta_path.read_text())
        if self.meta.get("format") != CACHE_FORMAT:
            raise ValueError(f"{str(meta_path)!r} has format {self.meta.get('format')!r}: expected {CACHE_FORMAT!r}")
        self.features = np.load(self.path / "features.npy", mmap_mode="r")

    def __len__(self) -> int:
        return len(self.features)

    def __getitem__(self, idx) -> torch.Tensor:
        return torch.from_numpy(np.asarray(self.features[idx], dtype=np.float32))

    def check_compatible(self, config: GEPConfig) -> None:
        """Raises ``ValueError`` when the cache was not computed with ``config``'s image size, views and checkpoint."""
        problems = []
        if self.meta["image_size"] != config.image_size:
            problems.append(f"image_size {self.meta['image_size']} != {config.image_size}")
        if self.meta["views"] != config.num_views:
            problems.append(f"views {self.meta['views']} != {config.num_views}")
        sha = file_sha256(config.checkpoint) if config.checkpoint else None
        if self.meta["checkpoint_sha256"] != sha:
            problems.append(f"checkpoint {self.meta['checkpoint']!r} (sha256 {str(self.meta['checkpoint_sha256'])[:12]}) differs from {config.checkpoint!r}")
        if problems:
            raise ValueError(f"GEP cache {str(self.path)!r} does not match the encoder config: " + "; ".join(problems) + " (rebuild it with `geoalign geometry cache`)")
