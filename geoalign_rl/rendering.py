"""Render-backend selection for SAPIEN (ManiSkill) and MuJoCo, GPU when present, CPU otherwise.

Call :func:`configure_rendering` before importing ``sapien``, ``mani_skill`` or ``mujoco``: it only
sets environment variables that the user has not set.

* SAPIEN needs a Vulkan device. Without an NVIDIA driver this is Mesa's lavapipe (software,
  ``llvmpipe``), whose ICD file must be named explicitly through ``VK_ICD_FILENAMES``.
* MuJoCo offscreen rendering goes through ``MUJOCO_GL`` (``egl`` by default; ``osmesa`` also works
  on CPU machines).

Example:
    >>> import os
    >>> env = configure_rendering()
    >>> env["MUJOCO_GL"] in ("egl", "osmesa", "glfw")
    True
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["configure_rendering", "nvidia_vulkan_icd", "lavapipe_icd", "has_cuda", "maniskill_backends"]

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
