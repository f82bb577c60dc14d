"""The RGB-D dataset format, episode splits and the external-folder importer."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from geoalign_rl.geometry.dataset import (
    FORMAT,
    PIXEL_CLASSES,
    UNLABELLED,
    FrameBuffer,
    RGBDDataset,
    RGBDWriter,
    frame_class_bits,
    import_rgbd_folder,
    make_splits,
    split_episodes,
)


def test_split_is_episode_level_and_seeded():
    s = split_episodes(100, seed=42)
    assert (len(s["train"]), len(s["val"]), len(s["test"])) == (90, 5, 5)
    assert sorted(s["train"] + s["val"] + s["test"]) == list(range(100))
    assert s == split_episodes(100, seed=42) and s != split_episodes(100, seed=1)
    small = split_episodes(3)
    assert all(len(v) == 1 for v in small.values())


def test_round_trip_and_memmap(tiny_dataset):
    ds = RGBDDataset(tiny_dataset.path)
    meta = json.loads((ds.path / "meta.json").read_text())
    assert meta["format"] == FORMAT and meta["frames"] == len(ds) == 24 and meta["episodes"] == 6
    assert isinstance(ds.rgb, np.memmap) and ds.rgb.dtype == np.uint8 and ds.rgb.shape == (24, 32, 32, 3)
    assert ds.depth.dtype == np.float32 and ds.raw_depth is not None
    frames = {s: set(ds.frames(s).tolist()) for s in ("train", "val", "test")}
    assert sum(map(len, frames.values())) == 24 and not (frames["train"] & frames["test"])
    for split, idx in frames.items():  # an episode's frames never straddle splits
        assert set(np.asarray(ds.episode)[list(idx)].tolist()) <= set(ds.splits[split])
    with pytest.raises(ValueError, match="split='dev'"):
        ds.frames("dev")


def test_writer_validates_and_is_atomic(tmp_path):
    w = RGBDWriter(tmp_path / "d", source="t")
    with pytest.raises(ValueError, match="expected uint8"):
        w.add(np.zeros((4, 4, 3), np.float32), np.ones((4, 4)), np.eye(3), 0)
    w.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), 0)
    with pytest.raises(ValueError, match=r"expected \(4, 4, 3\) like the first frame"):
        w.add(np.zeros((5, 4, 3), np.uint8), np.ones((5, 4)), np.eye(3), 0)
    assert not (tmp_path / "d").exists()  # nothing on disk before close
    w.close()
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    with pytest.raises(FileExistsError, match="already exists"):
        RGBDWriter(tmp_path / "d", source="t")
    with pytest.raises(FileNotFoundError, match="geoalign geometry render"):
        RGBDDataset(tmp_path / "nope")


def test_import_external_folder(tmp_path):
    root = tmp_path / "real"
    for ep in ("ep0", "ep1", "ep2"):
        (root / "rgb" / ep).mkdir(parents=True)
        (root / "depth" / ep).mkdir(parents=True)
        for i in range(2):
            Image.fromarray(np.full((6, 8, 3), 100, np.uint8)).save(root / "rgb" / ep / f"{i}.png")
            if ep == "ep1":
                np.save(root / "depth" / ep / f"{i}.npy", np.full((6, 8), 1.5, np.float32))
            else:
                Image.fromarray(np.full((6, 8), 750, np.uint16)).save(root / "depth" / ep / f"{i}.png")
    np.savetxt(root / "intrinsics.txt", np.array([[5, 0, 4], [0, 5, 3], [0, 0, 1]]))
    ds = import_rgbd_folder(root, tmp_path / "ds")
    assert len(ds) == 6 and ds.meta["episodes"] == 3
    depths = sorted({float(np.asarray(ds.depth[i]).mean()) for i in range(6)})
    assert depths == pytest.approx([0.75, 1.5])  # 16-bit PNG millimetres and .npy metres
    assert float(ds.intrinsics[0][0, 0]) == 5.0
    (root / "depth" / "ep2" / "1.png").unlink()
    with pytest.raises(FileNotFoundError, match="no depth for"):
        import_rgbd_folder(root, tmp_path / "ds2")


def test_held_out_episodes_form_test_objects_only():
    assert make_splits(100, seed=42) == split_episodes(100, seed=42)  # no held-out episodes: as before
    s = make_splits(23, held_out=[20, 21, 22], seed=0)
    assert s["test_objects"] == [20, 21, 22]
    regular = s["train"] + s["val"] + s["test"]
    assert sorted(regular) == list(range(20)) and not set(regular) & {20, 21, 22}
    assert {k: len(v) for k, v in s.items()} == {"train": 18, "val": 1, "test": 1, "test_objects": 3}
    with pytest.raises(ValueError, match=r"held_out=\[30\] is invalid"):
        make_splits(5, held_out=[30])


def test_pixel_classes_round_trip(tmp_path):
    w = RGBDWriter(tmp_path / "d", source="t")
    transparent, thin = PIXEL_CLASSES.index("transparent"), PIXEL_CLASSES.index("thin")
    for ep in range(4):
        classes = np.zeros((4, 4), np.uint8)
        classes[0, 0] = transparent if ep == 3 else thin
        w.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), ep, classes=classes)
    ds = w.close(seed=0, held_out=[3])
    assert ds.pixel_classes == PIXEL_CLASSES and ds.meta["has_classes"]
    assert ds.classes.shape == (4, 4, 4) and ds[3].classes[0, 0] == transparent
    assert np.asarray(ds.frame_classes).tolist() == [0b1001, 0b1001, 0b1001, 0b0101]  # bit 0: scene
    assert ds.splits["test_objects"] == [3] and ds.frames("test_objects").tolist() == [3]
    assert frame_class_bits(np.full((1, 2, 2), UNLABELLED, np.uint8)).tolist() == [0]  # unlabelled: no class


def test_frame_buffer_checks_classes():
    b = FrameBuffer()
    with pytest.raises(ValueError, match=r"classes of dtype int64 and shape \(4, 4\) is invalid"):
        b.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), 0, classes=np.zeros((4, 4), np.int64))
    b.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), 0, classes=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="classes must be given for every frame or for none"):
        b.add(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.eye(3), 0)


def test_a_store_of_the_old_format_still_reads(tiny_dataset):
    meta = json.loads((tiny_dataset.path / "meta.json").read_text())
    for key in ("has_classes", "pixel_classes"):  # what the writer of before test_objects left out
        meta.pop(key, None)
    (tiny_dataset.path / "meta.json").write_text(json.dumps(meta))
    ds = RGBDDataset(tiny_dataset.path)
    assert ds.classes is None and ds.frame_classes is None and ds.pixel_classes == () and ds[0].classes is None
    assert ds.frames("test").size > 0 and "test_objects" not in ds.splits
    with pytest.raises(ValueError, match="has no 'test_objects' split: it was rendered without held-out objects"):
        ds.frames("test_objects")
