"""GeoAlign-RL: state-guided spatial alignment for VLA policies, as a TorchRL framework.

The public names below are imported lazily, so ``import geoalign_rl`` stays cheap and does not pull
in simulators.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# Render backends are read when mujoco is imported, and `import torchrl` imports mujoco: set them
# (only where the user has not) before anything else of the package is imported.
from geoalign_rl.rendering import configure_rendering as _configure_rendering  # noqa: E402

_configure_rendering()

# public name -> module that defines it
_EXPORTS = {
    "load_depth_anything_v2": "geoalign_rl.models.depth_anything_v2",
    "DepthAnythingV2": "geoalign_rl.models.depth_anything_v2",
    "GEPConfig": "geoalign_rl.models.gep_encoder",
    "GEPEncoder": "geoalign_rl.models.gep_encoder",
    "GeoAlignConfig": "geoalign_rl.policy.config",
    "make_policy": "geoalign_rl.policy.actor",
    "DemoStore": "geoalign_rl.demos.store",
    "DemoWriter": "geoalign_rl.demos.store",
    "ActionChunkSampler": "geoalign_rl.demos.sampling",
    "make_env": "geoalign_rl.tasks.make",
    "make_batched_env": "geoalign_rl.tasks.make",
    "evaluate": "geoalign_rl.evaluation",
    "EpisodeRecord": "geoalign_rl.evaluation",
    "get_task": "geoalign_rl.tasks.registry",
    "list_tasks": "geoalign_rl.tasks.registry",
    "FinetuneConfig": "geoalign_rl.finetune.config",
    "DSRLTrainer": "geoalign_rl.finetune.dsrl",
    "load_finetuned_policy": "geoalign_rl.finetune.dsrl",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'geoalign_rl' has no attribute {name!r}")
