"""A MuJoCo env renders whatever was imported first: MuJoCo reads MUJOCO_GL at its first import (and
`import torchrl` imports it), so before geoalign_rl it picks GLFW, which has no context headless.
Each case runs in a fresh interpreter without MUJOCO_GL, PYOPENGL_PLATFORM or DISPLAY."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

_SCRIPT = textwrap.dedent(
    """
    {first}
    import geoalign_rl
    from geoalign_rl.tasks import make_env
    from geoalign_rl.rendering import mujoco_gl_backend

    env = make_env("aloha/plate_top", cameras=("cam_high",), image_size=32)
    td = env.reset()
    image = td.get(("observation", "image", "cam_high"))
    print("backend", mujoco_gl_backend()[0], "shape", tuple(image.shape), "mean", float(image.float().mean()))
    env.close()
    """
)

FIRST = {
    "torchrl": "from torchrl.envs.utils import check_env_specs",
    "mujoco": "import mujoco",
    "geoalign_rl": "",
}


def _run(first: str, **extra_env: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env.update(extra_env)
    out = subprocess.run([sys.executable, "-c", _SCRIPT.format(first=FIRST[first])], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("first", sorted(FIRST))
def test_mujoco_env_renders_whatever_was_imported_first(first):
    line = _run(first)
    assert "shape (3, 32, 32)" in line
    assert float(line.rsplit(" ", 1)[1]) > 1.0, line  # not a black image


def test_falls_back_to_osmesa_when_egl_has_no_device():
    # mujoco first leaves PyOpenGL unloaded, so a failing EGL (no device 99) can still give way to OSMesa.
    line = _run("mujoco", MUJOCO_EGL_DEVICE_ID="99")
    assert line.startswith("backend osmesa "), line
    assert float(line.rsplit(" ", 1)[1]) > 1.0, line
