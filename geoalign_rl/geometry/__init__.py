"""The GEP geometry branch outside the model: RGB-D data, SiLog post-training, depth metrics, feature cache.

* :mod:`~geoalign_rl.geometry.dataset`: the ``geoalign-rgbd/1`` on-disk format, episode splits
  (``test_objects``: the held-out objects), pixel classes, external folders.
* :mod:`~geoalign_rl.geometry.shards`: resumable writing, shard by shard, assembled into one dataset.
* :mod:`~geoalign_rl.geometry.render`: RGB-D frames from ManiSkill and MuJoCo (ALOHA) scenes.
* :mod:`~geoalign_rl.geometry.object_library` / :mod:`~geoalign_rl.geometry.mujoco_scene`: procedural
  objects (transparent, thin, reflective, opaque), the evaluation's held-out props, randomized scenes.
* :mod:`~geoalign_rl.geometry.raw_depth`: sensor-like raw depth (glass holes, thin-object and edge dropout, noise).
* :mod:`~geoalign_rl.geometry.losses` / :mod:`~geoalign_rl.geometry.metrics`: SiLog and the paper's depth table.
* :mod:`~geoalign_rl.geometry.train`: resumable post-training and evaluation.
* :mod:`~geoalign_rl.geometry.depth_report`: the table per test split and pixel class, before / after / constant.
* :mod:`~geoalign_rl.geometry.cache`: memory-mapped GEP features for frozen-encoder policy training.
"""
