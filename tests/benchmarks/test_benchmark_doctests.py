"""The ``>>>`` examples of the scripts in ``benchmarks/`` run (tests/test_docstrings.py walks only the package)."""

import doctest
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"

SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py") if ">>>" in p.read_text())


def test_the_scripts_with_examples_are_found():
    assert "symmetric_yaw_ceiling" in SCRIPTS and "yaw_breakdown" in SCRIPTS


@pytest.mark.parametrize("name", SCRIPTS)
def test_examples(benchmark_script, name):
    result = doctest.testmod(benchmark_script(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0, result
