"""Synthetic episodes for the store tests (no simulator)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from geoalign_rl import keys


def make_episode(length: int, action_dim: int = 3, offset: float = 0.0, image: int = 8, depth: bool = True) -> TensorDict:
    """An episode whose action at step t is ``offset + t`` in every dimension (easy to check chunks)."""
    t = torch.arange(length, dtype=torch.float32)
    td = TensorDict(
        {
            keys.image_key("cam"): (torch.arange(length) % 256).to(torch.uint8).view(-1, 1, 1, 1).expand(-1, 3, image, image).clone(),
            keys.STATE: torch.stack([t, -t], -1),
            keys.ACTION: (offset + t).unsqueeze(-1).expand(-1, action_dim).clone(),
            ("next", keys.DONE): t.eq(length - 1).unsqueeze(-1),
            ("next", keys.SUCCESS): t.eq(length - 1).unsqueeze(-1),
        },
        batch_size=[length],
    )
    if depth:
        td.set(keys.depth_key("cam"), torch.full((length, image, image), 0.5))
    return td


@pytest.fixture
def episode_factory():
    return make_episode
