"""`geoalign demos import` of a bad file: a one-line error naming the file, and no empty store
directory left behind by a failed import (an existing store is left as it was)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from geoalign_rl.cli import main
from geoalign_rl.demos.libero_hdf5 import import_libero_hdf5, write_libero_hdf5
from geoalign_rl.demos.maniskill_import import import_maniskill
from geoalign_rl.demos.store import DemoStore

LIBERO_TASK = "pick_up_the_alphabet_soup_and_place_it_in_the_basket"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _maniskill_index(path, control_mode="pd_ee_delta_pose"):
    index = {"env_info": {"env_id": "PickCube-v1", "env_kwargs": {"control_mode": control_mode}},
             "episodes": [{"episode_id": 0, "episode_seed": 0, "elapsed_steps": 3, "control_mode": control_mode}]}
    path.with_suffix(".json").write_text(json.dumps(index))
    return path


def test_maniskill_file_that_is_not_hdf5_is_named_in_one_line(tmp_path, capsys):
    traj = _maniskill_index(tmp_path / "plans.h5")
    traj.write_text("not an hdf5 file\n")
    assert main(["demos", "import", str(traj), "--out", str(tmp_path / "store")]) == 2
    line = _one_error_line(capsys)
    assert str(traj) in line and "HDF5" in line, line
    assert not (tmp_path / "store").exists()


class _FakeEnv:
    """Stands in for the replay env: the import fails on the file before it steps anything."""

    class config:
        control_mode = "pd_ee_delta_pose"

    def close(self):
        pass


def test_failed_maniskill_import_leaves_no_empty_store(tmp_path):
    traj = _maniskill_index(tmp_path / "plans.h5")
    with h5py.File(traj, "w") as h5:
        h5.create_group("not_a_trajectory")
    with pytest.raises(KeyError):
        import_maniskill(traj, tmp_path / "store", env=_FakeEnv())
    assert not (tmp_path / "store").exists()


def _libero_file(root, name=LIBERO_TASK):
    frames = [np.zeros((3, 16, 16, 3), np.uint8)]
    return write_libero_hdf5(root / f"{name}_demo.hdf5", frames, frames, [np.zeros((3, 8))], [np.zeros((3, 7))],
                             "pick the alphabet soup")


@pytest.mark.parametrize("problem", ["not hdf5", "unknown task", "missing file"])
def test_failed_libero_import_leaves_no_empty_store(tmp_path, problem):
    if problem == "not hdf5":
        path = tmp_path / f"{LIBERO_TASK}_demo.hdf5"
        path.write_text("not an hdf5 file\n")
    elif problem == "unknown task":
        path = _libero_file(tmp_path, "no_such_task")
    else:
        path = tmp_path / f"{LIBERO_TASK}_demo.hdf5"
    with pytest.raises((ValueError, FileNotFoundError), match="demo.hdf5"):
        import_libero_hdf5([path], tmp_path / "store", image_size=8)
    assert not (tmp_path / "store").exists()


def test_failed_import_keeps_an_existing_store(tmp_path):
    good = _libero_file(tmp_path)
    import_libero_hdf5([good], tmp_path / "store", image_size=8)
    bad = tmp_path / "other_demo.hdf5"
    bad.write_text("not an hdf5 file\n")
    with pytest.raises(ValueError):
        import_libero_hdf5([bad], tmp_path / "store", image_size=8)
    assert DemoStore(tmp_path / "store").num_episodes == 1
