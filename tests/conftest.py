"""Shared pytest set-up: the `slow` marker, render-backend environment variables, one torch thread."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.rendering import configure_rendering

configure_rendering()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow (make test-slow)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture(autouse=True)
def one_thread():
    """Every test runs torch single-threaded (restored afterwards). The tests use tiny tensors, which
    gain nothing from intra-op threads, and on a shared 2-core machine the thread hand-off dominated:
    a tiny training step took 1.5 s with 2 threads against 0.03 s with 1."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
