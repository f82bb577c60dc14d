"""Flags shared by subcommands, spelled once."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_common", "seed_arg"]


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


_COMMON = {
    "task": dict(type=str, help="task id, e.g. maniskill/PickCube-v1 or aloha/transparent_bottle"),
    "num": dict(type=int, help="number of items (demonstrations, frames) to produce"),
    "out": dict(type=Path, help="output directory"),
    "preset": dict(type=str, default="cpu", help="config preset: cpu or paper (default: cpu)"),
    "variant": dict(type=str, default="geoalign", help="policy variant (default: geoalign)"),
    "episodes": dict(type=int, help="evaluation episodes per task"),
    "seed": dict(type=seed_arg, default=0, help="random seed (default: 0)"),
    "ckpt": dict(type=Path, help="checkpoint file or directory"),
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
