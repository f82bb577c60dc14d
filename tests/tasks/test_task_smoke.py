"""Every registered task resets, steps, renders and scores (a few steps, small images)."""

from __future__ import annotations

import math

import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.tasks import make_env
from geoalign_rl.tasks.registry import list_tasks


# LIBERO's 130 tasks take ~10 s each to build: slow (--runslow); tests/envs/test_libero_env.py covers the env.
@pytest.mark.parametrize(
    "task_id",
    [pytest.param(t.id, marks=pytest.mark.slow) if t.suite.startswith("libero") else t.id for t in list_tasks()],
)
def test_reset_step_render_score(task_id):
    spec = [t for t in list_tasks() if t.id == task_id][0]
    env = make_env(task_id, image_size=32, max_episode_steps=2)
    try:
        assert env.camera_names == spec.cameras and env.instruction == spec.instruction
        env.set_seed(0)
        td = env.rollout(3)
        assert td.shape == (2,)  # truncated by the overridden budget
        assert bool(td["next", keys.TRUNCATED][-1]) or bool(td["next", keys.DONE][-1])
        for cam in spec.cameras:
            image = td[keys.image_key(cam)]
            assert image.shape == (2, 3, 32, 32) and image.dtype == torch.uint8
            assert image.float().std() > 1.0, f"{cam} renders a flat image"
        assert td["next", keys.SUCCESS].dtype == torch.bool
        assert all(math.isfinite(r) for r in td["next", keys.REWARD].flatten().tolist())
        assert td[keys.STATE].shape[-1] == len(env.state_layout)
    finally:
        env.close()
