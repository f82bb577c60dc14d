"""Render-backend selection for SAPIEN (ManiSkill) and MuJoCo, GPU when present, CPU otherwise.

Call :func:`configure_rendering` before importing ``sapien``, ``mani_skill`` or ``mujoco``: it only
sets environment variables that the user has not set.

* SAPIEN needs a Vulkan device. Without an NVIDIA driver this is Mesa's lavapipe (software,
  ``llvmpipe``), whose ICD file must be named explicitly through ``VK_ICD_FILENAMES``.
* MuJoCo offscreen rendering goes through ``MUJOCO_GL`` (``egl`` by default; ``osmesa`` also works
  on CPU machines). MuJoCo reads ``MUJOCO_GL`` once, at its first import, and ``import torchrl``
  imports it: imported before this package, it has picked GLFW, which has no context on a headless
  machine. :func:`mujoco_renderer` therefore gives ``mujoco.Renderer`` an offscreen context it
  chose itself (:func:`mujoco_gl_backend`: the one ``MUJOCO_GL`` names, then EGL, then OSMesa),
  whatever the import order.

Example:
    >>> import os
    >>> env = configure_rendering()
    >>> env["MUJOCO_GL"] in ("egl", "osmesa", "glfw")
    True
"""

from __future__ import annotations

import functools
import importlib
import os
import subprocess
import sys
import threading
from pathlib import Path

__all__ = ["configure_rendering", "nvidia_vulkan_icd", "lavapipe_icd", "has_cuda", "maniskill_backends",
           "mujoco_gl_backend", "mujoco_renderer"]

_NVIDIA_ICDS = (
    "/usr/share/vulkan/icd.d/nvidia_icd.json",
    "/etc/vulkan/icd.d/nvidia_icd.json",
    "/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json",
)
_LAVAPIPE_ICDS = (
    "/usr/share/vulkan/icd.d/lvp_icd.json",
    "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json",
)


def nvidia_vulkan_icd() -> str | None:
    """Path of an NVIDIA Vulkan ICD file, or ``None``."""
    return next((p for p in _NVIDIA_ICDS if Path(p).is_file()), None)


def lavapipe_icd() -> str | None:
    """Path of Mesa's lavapipe ICD file, or ``None`` (install ``mesa-vulkan-drivers`` >= 25)."""
    return next((p for p in _LAVAPIPE_ICDS if Path(p).is_file()), None)


def has_cuda() -> bool:
    """Whether torch sees a CUDA device (imports torch lazily)."""
    import torch

    return torch.cuda.is_available()


def configure_rendering() -> dict[str, str]:
    """Sets ``VK_ICD_FILENAMES`` (lavapipe, only without NVIDIA) and ``MUJOCO_GL`` if unset.

    Returns:
        The values now in force for ``VK_ICD_FILENAMES`` and ``MUJOCO_GL`` ("" when unset).
    """
    if "VK_ICD_FILENAMES" not in os.environ and "VK_DRIVER_FILES" not in os.environ:
        if nvidia_vulkan_icd() is None and (icd := lavapipe_icd()) is not None:
            os.environ["VK_ICD_FILENAMES"] = icd
    os.environ.setdefault("MUJOCO_GL", "egl")
    # MuJoCo's EGL backend through PyOpenGL needs the matching platform.
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return {
        "VK_ICD_FILENAMES": os.environ.get("VK_ICD_FILENAMES", ""),
        "MUJOCO_GL": os.environ["MUJOCO_GL"],
    }


def maniskill_backends(device: str = "auto") -> tuple[str, str]:
    """ManiSkill ``(sim_backend, render_backend)`` for ``device`` in ``auto``, ``cpu``, ``cuda``.

    ``auto`` picks the GPU backends (``physx_cuda``, ``sapien_cuda``) when CUDA and an NVIDIA Vulkan
    driver are present, and the CPU ones (``cpu``, ``sapien_cpu``) otherwise.
    """
    if device not in ("auto", "cpu", "cuda"):
        raise ValueError(f"device={device!r} is invalid: expected 'auto', 'cpu' or 'cuda'")
    if device == "auto":
        device = "cuda" if (nvidia_vulkan_icd() is not None and has_cuda()) else "cpu"
    return ("physx_cuda", "sapien_cuda") if device == "cuda" else ("cpu", "sapien_cpu")


# MuJoCo's offscreen context classes, by MUJOCO_GL name (mujoco.<name>.GLContext).
_MUJOCO_GL_BACKENDS = ("egl", "osmesa", "glfw")
# Renders one pixel through mujoco.Renderer: MuJoCo fails (FatalError) when it has no GL context.
_MUJOCO_GL_PROBE = (
    "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
    "r = mujoco.Renderer(m, 1, 1); r.update_scene(mujoco.MjData(m)); r.render(); r.close()"
)
_RENDERER_LOCK = threading.Lock()


def _mujoco_gl_candidates() -> list[str]:
    """Backends to try, in order: the one ``MUJOCO_GL`` names (after :func:`configure_rendering`), EGL, OSMesa."""
    named = os.environ.get("MUJOCO_GL", "").strip().lower()
    return list(dict.fromkeys([b for b in (named, "egl", "osmesa") if b in _MUJOCO_GL_BACKENDS]))


def _probe_in_subprocess(backend: str) -> str | None:
    """Renders a pixel with ``backend`` in a fresh interpreter: ``None`` when it works, else why not."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    if backend == "glfw":
        env.pop("PYOPENGL_PLATFORM")
    try:
        out = subprocess.run([sys.executable, "-c", _MUJOCO_GL_PROBE], env=env, capture_output=True, text=True,
                             timeout=60)
    except subprocess.TimeoutExpired:
        return "timed out after 60 s"
    if out.returncode == 0:
        return None
    return (out.stderr.strip().splitlines() or [f"exit code {out.returncode}"])[-1][:200]


def _probe_in_process(context_class: type) -> str | None:
    """Renders a pixel here through ``context_class``: ``None`` when it works, else why not."""
    try:
        renderer = _build_renderer(context_class, _tiny_model(), 1, 1)
        renderer.render()
        renderer.close()
    except Exception as error:  # mujoco.FatalError, RuntimeError or ImportError of the GL library
        return f"{type(error).__name__}: {error}"[:200]
    return None


def _tiny_model():
    import mujoco

    return mujoco.MjModel.from_xml_string("<mujoco/>")


def _build_renderer(context_class: type, model, height: int, width: int):
    """``mujoco.Renderer(model, height, width)`` on a context of ``context_class``.

    ``mujoco.Renderer`` has no context argument: it instantiates ``mujoco.gl_context.GLContext``
    (the class MuJoCo picked from ``MUJOCO_GL`` at its import), keeps the instance and uses only
    that instance afterwards. The public name is pointed at ``context_class`` for the construction
    only, under a lock, and put back.
    """
    import mujoco
    from mujoco import gl_context

    with _RENDERER_LOCK:
        picked = gl_context.GLContext
        gl_context.GLContext = context_class
        try:
            return mujoco.Renderer(model, height, width)
        finally:
            gl_context.GLContext = picked


@functools.cache
def mujoco_gl_backend() -> tuple[str, type]:
    """``(name, GLContext class)`` of the first MuJoCo offscreen backend that renders here (cached).

    Tries the backend ``MUJOCO_GL`` names (``egl`` unless the user set another), then EGL, then
    OSMesa. PyOpenGL fixes its platform at its first import, so while it is not imported yet each
    backend but the last is tried in a fresh interpreter (about half a second), and the first that
    renders is then loaded here; once it is imported, only its platform can load and the backends
    are tried in this process.

    Raises:
        RuntimeError: no backend renders; the message names each one tried and why it failed.
    """
    configure_rendering()
    candidates = _mujoco_gl_candidates()
    failures: list[str] = []
    for i, backend in enumerate(candidates):
        opengl_loaded = "OpenGL" in sys.modules
        if not opengl_loaded and i < len(candidates) - 1 and (why := _probe_in_subprocess(backend)) is not None:
            failures.append(f"{backend}: {why}")
            continue
        if not opengl_loaded and backend != "glfw":
            os.environ["PYOPENGL_PLATFORM"] = backend  # mujoco.<backend> refuses any other platform
        try:
            context_class = importlib.import_module(f"mujoco.{backend}").GLContext
        except Exception as error:  # ImportError: the GL library or PyOpenGL's platform does not match
            failures.append(f"{backend}: {type(error).__name__}: {error}"[:200])
            continue
        if (why := _probe_in_process(context_class)) is not None:
            failures.append(f"{backend}: {why}")
            continue
        os.environ["MUJOCO_GL"] = backend  # what later readers (robosuite) should pick too
        return backend, context_class
    raise RuntimeError(f"MuJoCo cannot render offscreen here: tried {', '.join(failures)}; "
                       "`geoalign doctor` shows which backends work (apt-get install libegl1 or libosmesa6)")


def mujoco_renderer(model, height: int, width: int):
    """A ``mujoco.Renderer(model, height, width)`` on the context of :func:`mujoco_gl_backend`.

    Works whatever imported ``mujoco`` first and whatever it picked from ``MUJOCO_GL`` then.
    """
    return _build_renderer(mujoco_gl_backend()[1], model, height, width)
