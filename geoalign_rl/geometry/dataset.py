"""Robot-domain RGB-D datasets: the on-disk format, its writer and reader, and external folders.

On-disk format (``geoalign-rgbd/1``), one directory, every array a memory-mappable ``.npy``::

    DATASET/
      meta.json            format, source, height, width, frames, episodes, cameras, splits, ...
      rgb.npy              uint8   [N, H, W, 3]   RGB
      depth.npy            float32 [N, H, W]      ground-truth metric depth in metres, 0 = invalid
      raw_depth.npy        float32 [N, H, W]      optional: sensor-like "raw" depth (holes = 0)
      intrinsics.npy       float32 [N, 3, 3]      OpenCV pinhole intrinsics of each frame
      episode.npy          int32   [N]            episode index of each frame
      camera.npy           int16   [N]            index into meta["cameras"]
      classes.npy          uint8   [N, H, W]      optional: pixel class, an index into PIXEL_CLASSES
                                                  (UNLABELLED = 255 where the renderer gives none)
      frame_classes.npy    uint8   [N]            with classes.npy: bit c set when class c is in the frame

``meta["splits"]`` maps ``train``/``val``/``test`` to episode indices: a seeded episode-level 90/5/5
split (the paper's ratio; frames of one episode never straddle splits). Episodes rendered with
held-out objects (the policy evaluation's props, see :mod:`~geoalign_rl.geometry.object_library`)
form a fourth split, ``test_objects``, and are in no other; stores written before it existed have
no ``test_objects`` split and no class masks, and read as before. ``meta["pixel_classes"]`` names
the class indices and ``meta["episode_info"]`` (rendered stores) says per episode what was in it.
A dataset is written into a temporary sibling directory and renamed into place, so a crash never
leaves a half dataset (:mod:`~geoalign_rl.geometry.shards` does the same for a render written
shard by shard).

External folders (:func:`import_rgbd_folder`) hold ``rgb/NAME.png|jpg``, ``depth/NAME.png`` (16-bit,
millimetres) or ``depth/NAME.npy`` (metres), and optionally ``intrinsics/NAME.txt|npy`` (3x3) or one
``intrinsics.txt|npy`` for all frames; sub-folders of ``rgb/`` (``rgb/EPISODE/NAME.png``) become
episodes, otherwise every frame is its own episode.

Example:
    >>> import numpy as np, tempfile, os
    >>> d = os.path.join(tempfile.mkdtemp(), "ds")
    >>> w = RGBDWriter(d, source="example")
    >>> for ep in range(4):
    ...     w.add(np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), np.float32), np.eye(3), episode=ep)
    >>> ds = w.close(seed=0)
    >>> len(ds), ds.height, ds.width, sorted(ds.splits)
    (4, 8, 8, ['test', 'train', 'val'])
    >>> ds.frames("train").size + ds.frames("val").size + ds.frames("test").size
    4
    >>> make_splits(5, held_out=[4], seed=0)["test_objects"]
    [4]
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geoalign_rl.atomic import atomic_dir

__all__ = ["FORMAT", "SPLITS", "PIXEL_CLASSES", "UNLABELLED", "FrameBuffer", "RGBDWriter", "RGBDDataset", "split_episodes",
           "make_splits", "dataset_meta", "frame_class_bits", "import_rgbd_folder", "read_image", "read_depth"]

FORMAT = "geoalign-rgbd/1"
SPLITS = ("train", "val", "test", "test_objects")
# Pixel classes of classes.npy (the index is the stored value): "scene" is the robot, table, floor
# and background; the others are the object classes of geoalign_rl.geometry.object_library.
PIXEL_CLASSES = ("scene", "opaque", "transparent", "thin", "reflective")
UNLABELLED = 255  # pixels of frames whose renderer gives no classes (ManiSkill)


def split_episodes(num_episodes: int, seed: int = 42, ratios: tuple[float, float, float] = (0.90, 0.05, 0.05)) -> dict[str, list[int]]:
    """Seeded episode-level split; val and test get at least one episode each when there are >= 3."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes={num_episodes} is invalid: expected at least 1")
    order = np.random.default_rng(seed).permutation(num_episodes).tolist()
    n_val = n_test = 0
    if num_episodes >= 3:
        n_val = max(1, round(ratios[1] * num_episodes))
        n_test = max(1, round(ratios[2] * num_episodes))
    test, val, train = order[:n_test], order[n_test : n_test + n_val], order[n_test + n_val :]
    return {"train": sorted(train), "val": sorted(val), "test": sorted(test)}


def make_splits(num_episodes: int, held_out: list[int] | tuple[int, ...] = (), seed: int = 42) -> dict[str, list[int]]:
    """:func:`split_episodes` of the episodes not in ``held_out``, which form ``test_objects`` (when any)."""
    held = sorted(set(int(e) for e in held_out))
    if any(not 0 <= e < num_episodes for e in held):
        raise ValueError(f"held_out={held} is invalid: expected episode indices in [0, {num_episodes})")
    regular = [e for e in range(num_episodes) if e not in set(held)]
    splits = {"train": [], "val": [], "test": []}
    if regular:
        splits = {k: [regular[i] for i in v] for k, v in split_episodes(len(regular), seed).items()}
    if held:
        splits["test_objects"] = held
    return splits


def frame_class_bits(classes: np.ndarray) -> np.ndarray:
    """Per frame of ``classes`` ``[N, H, W]``, a uint8 with bit ``c`` set when pixel class ``c`` occurs."""
    classes = np.asarray(classes)
    bits = np.zeros(len(classes), np.uint8)
    for c in range(len(PIXEL_CLASSES)):
        bits |= (classes == c).reshape(len(classes), -1).any(1).astype(np.uint8) << c
    return bits


def dataset_meta(source: str, height: int, width: int, frames: int, episodes: int, cameras: list[str], has_raw_depth: bool,
                 has_classes: bool, splits: dict[str, list[int]], split_seed: int, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``meta.json`` of a dataset (one owner for the fields every writer fills)."""
    meta = {
        "format": FORMAT,
        "source": source,
        "height": int(height),
        "width": int(width),
        "frames": int(frames),
        "episodes": int(episodes),
        "cameras": list(cameras),
        "has_raw_depth": bool(has_raw_depth),
        "has_classes": bool(has_classes),
        "depth_unit": "m",
        "split_seed": split_seed,
        "splits": splits,
    }
    if has_classes:
        meta["pixel_classes"] = list(PIXEL_CLASSES)
    return {**meta, **(extra or {})}


class FrameBuffer:
    """Frames collected in memory, checked as they come: one frame shape, and raw depth and pixel
    classes given for every frame or for none."""

    def __init__(self):
        self.cameras: list[str] = []
        self._rgb, self._depth, self._raw, self._classes, self._K, self._ep, self._cam = [], [], [], [], [], [], []

    def add(self, rgb: np.ndarray, depth: np.ndarray, intrinsic: np.ndarray, episode: int, camera: str = "camera",
            raw_depth: np.ndarray | None = None, classes: np.ndarray | None = None) -> None:
        """Adds one frame: RGB uint8 ``[H, W, 3]``, depth metres ``[H, W]`` (0 = invalid), ``K [3, 3]``,
        optionally a raw depth ``[H, W]`` and pixel classes uint8 ``[H, W]`` (indices into PIXEL_CLASSES)."""
        rgb = np.asarray(rgb)
        depth = np.asarray(depth, dtype=np.float32)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb of dtype {rgb.dtype} and shape {rgb.shape} is invalid: expected uint8 [H, W, 3]")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth of shape {depth.shape} is invalid: expected {rgb.shape[:2]} like the RGB")
        if self._rgb and rgb.shape != self._rgb[0].shape:
            raise ValueError(f"frame of shape {rgb.shape} is invalid: expected {self._rgb[0].shape} like the first frame")
        if self._rgb and (raw_depth is not None) != bool(self._raw):
            raise ValueError("raw_depth must be given for every frame or for none")
        if self._rgb and (classes is not None) != bool(self._classes):
            raise ValueError("classes must be given for every frame or for none")
        if classes is not None:
            classes = np.asarray(classes)
            if classes.dtype != np.uint8 or classes.shape != rgb.shape[:2]:
                raise ValueError(f"classes of dtype {classes.dtype} and shape {classes.shape} is invalid: expected uint8 {rgb.shape[:2]}")
            self._classes.append(classes)
        if camera not in self.cameras:
            self.cameras.append(camera)
        self._rgb.append(rgb)
        self._depth.append(np.where(np.isfinite(depth), depth, 0.0).astype(np.float32))
        if raw_depth is not None:
            self._raw.append(np.asarray(raw_depth, dtype=np.float32))
        self._K.append(np.asarray(intrinsic, dtype=np.float32).reshape(3, 3))
        self._ep.append(int(episode))
        self._cam.append(self.cameras.index(camera))

    def __len__(self) -> int:
        return len(self._rgb)

    @property
    def episodes(self) -> list[int]:
        """The episode indices of the frames, sorted, once each."""
        return sorted(set(self._ep))

    def arrays(self) -> dict[str, np.ndarray]:
        """The frames stacked under their file names (``episode`` as given, ``camera`` into :attr:`cameras`)."""
        arrays = {
            "rgb": np.stack(self._rgb),
            "depth": np.stack(self._depth),
            "intrinsics": np.stack(self._K),
            "episode": np.array(self._ep, dtype=np.int32),
            "camera": np.array(self._cam, dtype=np.int16),
        }
        if self._raw:
            arrays["raw_depth"] = np.stack(self._raw)
        if self._classes:
            arrays["classes"] = np.stack(self._classes)
            arrays["frame_classes"] = frame_class_bits(arrays["classes"])
        return arrays


class RGBDWriter(FrameBuffer):
    """Collects frames in memory and writes one dataset directory atomically on :meth:`close`."""

    def __init__(self, path: str | os.PathLike, source: str, extra_meta: dict[str, Any] | None = None):
        super().__init__()
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"dataset directory {str(self.path)!r} already exists: choose a new --out or remove it")
        self.source = source
        self.extra_meta = dict(extra_meta or {})

    def close(self, seed: int = 42, held_out: list[int] | tuple[int, ...] = ()) -> RGBDDataset:
        """Writes the dataset (temporary directory, then rename) and returns it opened; the episodes
        ``held_out`` (as given to :meth:`add`) form the ``test_objects`` split."""
        if not self._rgb:
            raise ValueError(f"no frames were added to {str(self.path)!r}")
        episodes = self.episodes
        remap = {e: i for i, e in enumerate(episodes)}
        arrays = self.arrays()
        arrays["episode"] = np.array([remap[e] for e in self._ep], dtype=np.int32)
        H, W = arrays["rgb"].shape[1:3]
        splits = make_splits(len(episodes), [remap[e] for e in held_out if e in remap], seed)
        meta = dataset_meta(self.source, H, W, len(self), len(episodes), self.cameras, "raw_depth" in arrays,
                            "classes" in arrays, splits, seed, self.extra_meta)
        with atomic_dir(self.path) as tmp:
            for name, arr in arrays.items():
                np.save(tmp / f"{name}.npy", arr)
            (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        return RGBDDataset(self.path)


@dataclass
class _Frame:
    rgb: np.ndarray
    depth: np.ndarray
    intrinsic: np.ndarray
    raw_depth: np.ndarray | None
    classes: np.ndarray | None = None


class RGBDDataset:
    """A ``geoalign-rgbd/1`` directory, memory-mapped. ``ds[i]`` is a frame; :meth:`frames` lists a split."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{str(self.path)!r} is not an RGB-D dataset: expected {str(meta_path)!r} (make one with `geoalign geometry render`)")
        self.meta = json.loads(meta_path.read_text())
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{str(meta_path)!r} has format {self.meta.get('format')!r}: expected {FORMAT!r}")
        self.rgb = np.load(self.path / "rgb.npy", mmap_mode="r")
        self.depth = np.load(self.path / "depth.npy", mmap_mode="r")
        self.intrinsics = np.load(self.path / "intrinsics.npy", mmap_mode="r")
        self.episode = np.load(self.path / "episode.npy", mmap_mode="r")
        self.raw_depth = self._optional("raw_depth")
        # Pixel classes: None in stores written before they existed (per-class metrics are skipped).
        self.classes = self._optional("classes")
        self.frame_classes = self._optional("frame_classes")
        n = len(self.rgb)
        for name in ("depth", "intrinsics", "episode", "raw_depth", "classes", "frame_classes"):
            arr = getattr(self, name)
            if arr is not None and len(arr) != n:
                raise ValueError(f"{str(self.path)!r}: {name}.npy has {len(arr)} frames, expected {n} like rgb.npy")
        self.splits: dict[str, list[int]] = self.meta["splits"]

    def _optional(self, name: str) -> np.ndarray | None:
        path = self.path / f"{name}.npy"
        return np.load(path, mmap_mode="r", allow_pickle=False) if path.is_file() else None

    @property
    def height(self) -> int:
        return int(self.meta["height"])

    @property
    def width(self) -> int:
        return int(self.meta["width"])

    @property
    def pixel_classes(self) -> tuple[str, ...]:
        """The names of the class indices of :attr:`classes` (empty when the store has none)."""
        return tuple(self.meta.get("pixel_classes", PIXEL_CLASSES)) if self.classes is not None else ()

    def __len__(self) -> int:
        return len(self.rgb)

    def __getitem__(self, i: int) -> _Frame:
        raw = None if self.raw_depth is None else np.asarray(self.raw_depth[i])
        classes = None if self.classes is None else np.asarray(self.classes[i])
        return _Frame(np.asarray(self.rgb[i]), np.asarray(self.depth[i]), np.asarray(self.intrinsics[i]), raw, classes)

    def frames(self, split: str) -> np.ndarray:
        """Frame indices of ``split`` (``train``, ``val``, ``test``, ``test_objects`` or ``all``)."""
        if split == "all":
            return np.arange(len(self))
        if split not in SPLITS:
            raise ValueError(f"split={split!r} is invalid: expected one of {(*SPLITS, 'all')}")
        if split not in self.splits:
            raise ValueError(f"{str(self.path)!r} has no {split!r} split: it was rendered without held-out objects "
                             "(render with `geoalign geometry render --objects library --held-out-objects N`)")
        return np.flatnonzero(np.isin(np.asarray(self.episode), self.splits[split]))


def read_image(path: Path) -> np.ndarray:
    """RGB uint8 ``[H, W, 3]`` from a PNG/JPEG file."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def read_depth(path: Path) -> np.ndarray:
    """Metric depth ``[H, W]`` in metres from a 16-bit PNG in millimetres or a ``.npy`` in metres."""
    if path.suffix == ".npy":
        d = np.load(path, allow_pickle=False).astype(np.float32)
    elif path.suffix == ".png":
        from PIL import Image

        with Image.open(path) as im:
            arr = np.asarray(im)
        if arr.dtype not in (np.uint16, np.int32, np.int16, np.uint32):
            raise ValueError(f"depth PNG {str(path)!r} has dtype {arr.dtype}: expected a 16-bit PNG in millimetres")
        d = arr.astype(np.float32) / 1000.0
    else:
        raise ValueError(f"depth file {str(path)!r} is invalid: expected a 16-bit .png (mm) or a .npy (metres)")
    if d.ndim != 2:
        raise ValueError(f"depth {str(path)!r} has shape {d.shape}: expected [H, W]")
    return d


def _default_intrinsic(h: int, w: int) -> np.ndarray:
    f = 0.5 * w / np.tan(np.deg2rad(60.0) / 2)  # 60 degree horizontal field of view
    return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], np.float32)


def _read_K(path: Path) -> np.ndarray:
    K = np.load(path, allow_pickle=False) if path.suffix == ".npy" else np.loadtxt(path)
    K = np.asarray(K, dtype=np.float32)
    if K.size != 9:
        raise ValueError(f"intrinsics {str(path)!r} has {K.size} values: expected a 3x3 matrix")
    return K.reshape(3, 3)


def import_rgbd_folder(folder: str | os.PathLike, out: str | os.PathLike, seed: int = 42) -> RGBDDataset:
    """Converts an external RGB-D folder (see the module docstring) into a dataset at ``out``."""
    folder = Path(folder)
    rgb_dir, depth_dir, k_dir = folder / "rgb", folder / "depth", folder / "intrinsics"
    if not rgb_dir.is_dir() or not depth_dir.is_dir():
        raise FileNotFoundError(f"{str(folder)!r} is not an RGB-D folder: expected sub-folders rgb/ and depth/")
    images = sorted(p for p in rgb_dir.rglob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not images:
        raise FileNotFoundError(f"no .png/.jpg images under {str(rgb_dir)!r}")
    shared_K = next((folder / f"intrinsics{s}" for s in (".txt", ".npy") if (folder / f"intrinsics{s}").is_file()), None)
    writer = RGBDWriter(out, source=f"folder:{folder}")
    episodes: dict[str, int] = {}
    for i, img_path in enumerate(images):
        rel = img_path.relative_to(rgb_dir).with_suffix("")
        depth_path = next((depth_dir / rel.with_suffix(s) for s in (".png", ".npy") if (depth_dir / rel.with_suffix(s)).is_file()), None)
        if depth_path is None:
            raise FileNotFoundError(f"no depth for {str(img_path)!r}: expected {str(depth_dir / rel)}.png (16-bit mm) or .npy (metres)")
        rgb, depth = read_image(img_path), read_depth(depth_path)
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth {str(depth_path)!r} has shape {depth.shape}: expected {rgb.shape[:2]} like {str(img_path)!r}")
        k_path = next((k_dir / rel.with_suffix(s) for s in (".txt", ".npy") if (k_dir / rel.with_suffix(s)).is_file()), shared_K)
        K = _read_K(k_path) if k_path is not None else _default_intrinsic(*rgb.shape[:2])
        key = str(rel.parent) if len(rel.parts) > 1 else str(i)
        episode = episodes.setdefault(key, len(episodes))
        writer.add(rgb, depth, K, episode=episode)
    return writer.close(seed=seed)
