"""Demonstrations: the on-disk store, collection with experts, ManiSkill import, sampling, stats.

See :mod:`geoalign_rl.demos.store` (and ``geoalign_rl/demos/README.md``) for the on-disk format.

* :class:`DemoWriter` / :class:`DemoStore`: write (atomic per-episode commits, resume) and read
  (memory-mapped TensorDict, TorchRL ``TensorStorage`` and ``SliceSampler`` replay buffer).
* :func:`collect` / :class:`CollectConfig`: run a task's expert until N successful demonstrations.
* :func:`import_maniskill`: replay ManiSkill ``.h5``/``.json`` trajectories to render observations.
* :class:`ActionChunkSampler`: training batches with 16-step action chunks and padding masks.
* :func:`compute_stats`, :func:`summarize`, :func:`validate_store`: statistics, ``info``, ``validate``.
"""

from geoalign_rl.demos.collection import CollectConfig, CollectReport, collect, register_policy_expert
from geoalign_rl.demos.maniskill_import import ImportReport, import_maniskill
from geoalign_rl.demos.recording import record_episode
from geoalign_rl.demos.sampling import ActionChunkSampler
from geoalign_rl.demos.stats import FeatureStats, compute_stats, load_stats, save_stats, summarize
from geoalign_rl.demos.store import DemoStore, DemoStoreError, DemoWriter, EpisodeInfo
from geoalign_rl.demos.validate import Problem, validate_store

__all__ = [
    "DemoStore",
    "DemoWriter",
    "DemoStoreError",
    "EpisodeInfo",
    "ActionChunkSampler",
    "CollectConfig",
    "CollectReport",
    "collect",
    "register_policy_expert",
    "import_maniskill",
    "ImportReport",
    "record_episode",
    "FeatureStats",
    "compute_stats",
    "save_stats",
    "load_stats",
    "summarize",
    "validate_store",
    "Problem",
]
