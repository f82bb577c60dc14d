"""Shared fixtures of the diagnostics tests: a tiny policy for two ALOHA cameras at 28x28."""

from __future__ import annotations

import copy

import pytest
import torch

from geoalign_rl.policy.actor import make_policy, tiny_config

TASK = "aloha/plate_top"
CAMERAS = ("cam_high", "cam_right_wrist")


def aloha_tiny_config(**overrides):
    """The tiny test config with ALOHA's interface: 2 cameras at 28x28, 14-D state and action."""
    return tiny_config(camera_names=CAMERAS, state_dim=14, action_dim=14, processor={"relative_action_dims": ()},
                       **overrides)


@pytest.fixture(scope="session")
def _actor_cache():
    return {}


@pytest.fixture
def aloha_actor(_actor_cache):
    """``aloha_actor(variant="geoalign")``: a fresh copy of a tiny ALOHA actor with intermediates kept."""

    def build(variant="geoalign"):
        if variant not in _actor_cache:  # seeded: its weights (and the episodes it runs) do not depend on test order
            torch.manual_seed(0)
            _actor_cache[variant] = make_policy(aloha_tiny_config(), variant=variant, keep_intermediates=True)
        return copy.deepcopy(_actor_cache[variant])

    return build


@pytest.fixture
def aloha_env():
    """``aloha_env(**overrides)``: tiny ALOHA envs with measured depth, closed after the test."""
    from geoalign_rl.tasks import make_env

    made = []

    def build(**overrides):
        env = make_env(TASK, cameras=CAMERAS, image_size=28, depth=True, **overrides)
        made.append(env)
        return env

    yield build
    for env in made:
        env.close()
