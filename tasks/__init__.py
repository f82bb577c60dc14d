"""Task definitions, their registry and their scripted experts, and the env factories by task id.

This folder is installed as ``geoalign_rl.tasks`` (see the package mapping in pyproject.toml); it
is never a top-level ``tasks`` module.

* :func:`make_env` builds the TorchRL env of any registered task id
  (:mod:`geoalign_rl.tasks.registry`), e.g. ``make_env("maniskill/PickCube-v1",
  cameras=("base_camera", "hand_camera"), image_size=128)`` or ``make_env("aloha/transfer_cube")``.
* :func:`make_batched_env` runs several of them as a ``ParallelEnv`` (or ``SerialEnv``).

Both live in :mod:`geoalign_rl.tasks.make`. Layers: ``tasks`` imports ``envs`` (the simulator
adapters), never the other way round.
"""

from __future__ import annotations

from typing import Any

if __name__ == "tasks":  # imported as a top-level module, e.g. `import tasks` from the repository root
    raise ImportError("'tasks' is not a top-level module: import geoalign_rl.tasks instead")

__all__ = ["make_env", "make_batched_env"]

# Imported on first use: `import geoalign_rl.tasks.registry` alone stays free of torch and the env adapters.
_LAZY = {"make_env": "geoalign_rl.tasks.make", "make_batched_env": "geoalign_rl.tasks.make"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'geoalign_rl.tasks' has no attribute {name!r}")
