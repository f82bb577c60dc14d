"""LIBERO demo HDF5 files (robomimic layout, written here) round-trip into the demonstration store."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.cli import main
from geoalign_rl.demos.libero_hdf5 import import_libero_hdf5, libero_task_of_file, write_libero_hdf5
from geoalign_rl.demos.store import DemoStore
from geoalign_rl.envs.libero import STATE_LAYOUT

pytest.importorskip("h5py")

TASK = "libero_spatial/pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate"
FILE_INSTRUCTION = "pick the akita black bowl on the wooden cabinet and place it on the plate"


def _demo(rng, length: int, size: int = 16):
    """A demo whose images have a bright top row in the *raw* (OpenGL, bottom-row-first) order."""
    raw = rng.integers(0, 100, size=(length, size, size, 3), dtype=np.uint8)
    raw[:, -1] = 255  # the raw image's last row is the scene's top row
    raw[:, :, 0] = 7  # and its first column the scene's left column
    state = rng.normal(size=(length, 8))
    actions = rng.uniform(-1, 1, size=(length, 7))
    return raw, raw.copy(), state, actions


@pytest.fixture
def demo_file(tmp_path):
    rng = np.random.default_rng(0)
    demos = [_demo(rng, n) for n in (5, 7)]
    path = tmp_path / f"{TASK.split('/')[1]}_demo.hdf5"
    write_libero_hdf5(path, *[[d[i] for d in demos] for i in range(4)], FILE_INSTRUCTION)
    return path, demos


def test_round_trip_into_the_store(tmp_path, demo_file):
    path, demos = demo_file
    report = import_libero_hdf5([path], tmp_path / "store", image_size=16)
    assert report.committed == ["episode_000000", "episode_000001"]
    store = DemoStore(tmp_path / "store")
    assert store.num_episodes == 2 and store.num_frames == 12
    for index, (raw, _, state, actions) in enumerate(demos):
        info, episode = store.episode_info(index), store.episode(index)
        assert info.task == TASK and info.seed == index and info.success and info.length == len(actions)
        assert info.instruction == "pick up the black bowl on the wooden cabinet and place it on the plate"  # the env's
        assert info.extra["file_instruction"] == FILE_INSTRUCTION
        np.testing.assert_allclose(episode[keys.ACTION].numpy(), actions, rtol=0, atol=1e-6)
        np.testing.assert_allclose(episode[keys.STATE].numpy(), state, rtol=0, atol=1e-6)
        image = episode[keys.image_key("agentview")]  # [T, 3, H, W], right side up as the env serves
        assert image.shape == (len(actions), 3, 16, 16)
        assert torch.equal(image, torch.from_numpy(raw[:, ::-1].copy()).permute(0, 3, 1, 2))
        assert bool((image[:, :, 0, 1:] == 255).all()) and bool((image[:, :, :, 0] == 7).all())  # top on top, left on left
        assert keys.image_key("robot0_eye_in_hand") in episode.keys(include_nested=True)
        done = episode["next", keys.DONE].reshape(-1)
        assert bool(done[-1]) and not bool(done[:-1].any())
    assert len(STATE_LAYOUT) == store.frames[keys.STATE].shape[-1]


def test_resize_flip_conventions_and_resume(tmp_path, demo_file):
    path, demos = demo_file
    out = tmp_path / "store"
    import_libero_hdf5([path], out, image_size=16, image_flip="rotate180", cameras=("agentview",))
    image = DemoStore(out).episode(0)[keys.image_key("agentview")]
    assert bool((image[:, :, 0, :-1] == 255).all())  # rotate180 keeps the top row on top ...
    assert bool((image[:, :, :, -1] == 7).all())  # ... and mirrors: the left column is now on the right
    again = import_libero_hdf5([path], out, image_size=16, image_flip="rotate180", cameras=("agentview",))
    assert again.committed == [] and len(again.skipped) == 2
    import_libero_hdf5([path], tmp_path / "small", image_size=(8, 12))
    small = DemoStore(tmp_path / "small").episode(0)[keys.image_key("agentview")].float()
    assert small.shape == (5, 3, 8, 12)
    assert float(small[:, :, 0].mean()) > 1.5 * float(small[:, :, -1].mean())  # resized, top row still brightest
    # A file stored right side up ("opencv") reads the same as its raw twin.
    twin = tmp_path / "opencv" / path.name
    twin.parent.mkdir()
    write_libero_hdf5(twin, [d[0][:, ::-1] for d in demos], [d[1][:, ::-1] for d in demos], [d[2] for d in demos],
                      [d[3] for d in demos], FILE_INSTRUCTION, image_convention="opencv")
    import_libero_hdf5([twin], tmp_path / "store_cv", image_size=16)
    import_libero_hdf5([path], tmp_path / "store_gl", image_size=16)
    assert torch.equal(DemoStore(tmp_path / "store_cv").frames[keys.image_key("agentview")],
                       DemoStore(tmp_path / "store_gl").frames[keys.image_key("agentview")])


def test_bad_input_is_named(tmp_path, demo_file):
    path, _ = demo_file
    with pytest.raises(ValueError, match="cannot tell the LIBERO task"):
        libero_task_of_file(tmp_path / "unknown_task_demo.hdf5")
    bad = tmp_path / "open_the_middle_drawer_of_the_cabinet_demo.hdf5"
    bad.write_text("not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5"):
        import_libero_hdf5([bad], tmp_path / "store")
    with pytest.raises(KeyError, match="no task"):
        import_libero_hdf5([path], tmp_path / "store", task_id="libero_spatial/nope")


def test_cli_import_format_libero(tmp_path, demo_file, capsys):
    path, _ = demo_file
    out = tmp_path / "cli_store"
    assert main(["demos", "import", "--format", "libero", str(path), "--out", str(out), "--image-size", "8"]) == 0
    assert "2 LIBERO demos imported" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["num_frames"] == 12 and manifest["collection"]["source"] == "libero_hdf5"
    assert main(["demos", "import", "--format", "libero", str(tmp_path / "missing_demo.hdf5"), "--out", str(out)]) == 2
