"""Shared fixtures of the policy tests: tiny policies built once per session and copied."""

from __future__ import annotations

import copy

import pytest
import torch

from geoalign_rl import make_policy
from geoalign_rl.policy.actor import tiny_config


@pytest.fixture(scope="session")
def tiny_policy():
    """``tiny_policy(variant, **make_policy_kwargs)``: a fresh copy of a tiny-config actor."""
    cache = {}

    def build(variant="geoalign", **kwargs):
        key = (variant, tuple(sorted(kwargs.items())))
        if key not in cache:
            cache[key] = make_policy(tiny_config(), variant=variant, **kwargs)
        return copy.deepcopy(cache[key])

    return build


