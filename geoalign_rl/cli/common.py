"""Flags shared by subcommands, spelled once."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["INITIAL_NOISE_CHOICES", "add_common", "seed_arg", "positive_int", "non_negative_int"]

# The --initial-noise choices: geoalign_rl.policy.config.INITIAL_NOISE, spelled here so that parsing
# the command line imports no torch (tests/cli/test_cli.py checks that the two agree).
INITIAL_NOISE_CHOICES = ("gaussian", "zeros", "episode")


def seed_arg(text: str) -> int:
    """The ``type=`` of every seed flag: a non-negative integer, or a one-line argparse error.

    A negative seed would otherwise reach the envs as their "no seed" sentinel and run unseeded.

    Example:
        >>> seed_arg("7")
        7
        >>> seed_arg("-1")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: '-1' is invalid: expected a non-negative integer
    """
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: expected a non-negative integer")
    return value


def positive_int(text: str) -> int:
    """The ``type=`` of every count or size flag (``--episodes``, ``--steps``, ``--batch-size``, ...):
    an integer >= 1, or a one-line argparse error (a zero would run nothing or fail deep inside).

    Example:
        >>> positive_int("3")
        3
        >>> positive_int("0")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: '0' is invalid: expected a positive integer
    """
    return _int_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """The ``type=`` of a flag where 0 means "none" (``--record``, ``--eval-every``): an integer >= 0."""
    return _int_at_least(text, 0, "a non-negative integer")


def _int_at_least(text: str, low: int, expected: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: expected {expected}")
    return value


_COMMON = {
    "task": dict(type=str, help="task id, e.g. maniskill/PickCube-v1 or aloha/transparent_bottle"),
    "num": dict(type=positive_int, help="number of items (demonstrations, frames) to produce"),
    "out": dict(type=Path, help="output directory"),
    "preset": dict(type=str, default="cpu", help="config preset: cpu or paper, tiny where the config has one "
                   "(default: cpu)"),
    "variant": dict(type=str, default="geoalign", help="policy variant (default: geoalign)"),
    "episodes": dict(type=positive_int, help="evaluation episodes per task"),
    "seed": dict(type=seed_arg, default=0, help="random seed (default: 0)"),
    "ckpt": dict(type=Path, help="policy checkpoint directory (geoalign train's RUN/policy), or the "
                 "model.safetensors inside it"),
}


def add_common(parser: argparse.ArgumentParser, *names: str, **overrides: dict) -> None:
    """Adds the common flags ``names`` to ``parser``; ``overrides[name]`` updates their kwargs.

    Example:
        >>> p = argparse.ArgumentParser()
        >>> add_common(p, "seed", "out", out={"required": True})
        >>> p.parse_args(["--out", "x"]).seed
        0
        >>> p.parse_args(["--out", "x", "--seed", "3"]).seed
        3
    """
    for name in names:
        if name not in _COMMON:
            raise ValueError(f"unknown common flag {name!r}: expected one of {sorted(_COMMON)}")
        kwargs = {**_COMMON[name], **overrides.get(name, {})}
        parser.add_argument(f"--{name}", **kwargs)
