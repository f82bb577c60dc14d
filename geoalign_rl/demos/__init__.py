"""Demonstrations: the on-disk store, collection with experts, ManiSkill import, sampling, stats.

See :mod:`geoalign_rl.demos.store` (and ``geoalign_rl/demos/README.md``) for the on-disk format.
"""

from geoalign_rl.demos.sampling import ActionChunkSampler
from geoalign_rl.demos.store import DemoStore, DemoStoreError, DemoWriter, EpisodeInfo

__all__ = ["DemoStore", "DemoWriter", "DemoStoreError", "EpisodeInfo", "ActionChunkSampler"]
