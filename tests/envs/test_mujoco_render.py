"""MuJoCo renders the same ALOHA frame through EGL and OSMesa (each in its own process)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("gym_aloha")

SCRIPT = """
import sys, numpy as np
from geoalign_rl import keys
from geoalign_rl.tasks import make_env
env = make_env("aloha/transfer_cube", image_size=32)
env.set_seed(0)
td = env.reset()
np.save(sys.argv[1], np.stack([td[keys.image_key(c)].numpy() for c in env.camera_names]))
env.close()
"""


def test_egl_and_osmesa_render_the_same_frames(tmp_path):
    frames = {}
    for gl in ("egl", "osmesa"):
        out = tmp_path / f"{gl}.npy"
        env = {**os.environ, "MUJOCO_GL": gl, "PYOPENGL_PLATFORM": gl}
        run = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        frames[gl] = np.load(out).astype(int)
    assert frames["egl"].shape == (3, 3, 32, 32) and frames["egl"].std() > 10
    assert np.abs(frames["egl"] - frames["osmesa"]).mean() < 1.0
