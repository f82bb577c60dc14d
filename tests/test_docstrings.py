"""Every `>>>` example in the package's docstrings runs and prints what it says."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import geoalign_rl

# Modules whose examples need something the default run does not have go here, with the reason.
SKIP: dict[str, str] = {}


def _modules():
    for info in pkgutil.walk_packages(geoalign_rl.__path__, "geoalign_rl."):
        yield info.name
    for sub in ("geoalign_rl.envs", "geoalign_rl.tasks"):
        pkg = importlib.import_module(sub)
        yield sub
        for info in pkgutil.walk_packages(pkg.__path__, sub + "."):
            yield info.name


@pytest.mark.parametrize("name", sorted(set(_modules())))
def test_docstring_examples(name):
    if name in SKIP:
        pytest.skip(SKIP[name])
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} docstring example(s) failed in {name}"
