"""Flags shared by subcommands, spelled once."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_common"]

_COMMON = {
    "task": dict(type=str, help="task id, e.g. maniskill/PickCube-v1 or aloha/transparent_bottle"),
    "num": dict(type=int, help="number of items (demonstrations, frames) to produce"),
    "out": dict(type=Path, help="output directory"),
    "preset": dict(type=str, default="cpu", help="config preset: cpu or paper (default: cpu)"),
    "variant": dict(type=str, default="geoalign", help="policy variant (default: geoalign)"),
    "episodes": dict(type=int, help="evaluation episodes per task"),
    "seed": dict(type=int, default=0, help="random seed (default: 0)"),
    "ckpt": dict(type=Path, help="checkpoint file or directory"),
}


def add_common(parser: argparse.ArgumentParser, *names: str, **overrides: dict) -> None:
    """Adds the common flags ``names`` to ``parser``; ``overrides[name]`` updates their kwargs.

    Example:
        >>> p = argparse.ArgumentParser()
        >>> add_common(p, "seed", "out", out={"required": True})
        >>> p.parse_args(["--out", "x"]).seed
        0
    """
    for name in names:
        if name not in _COMMON:
            raise ValueError(f"unknown common flag {name!r}: expected one of {sorted(_COMMON)}")
        kwargs = {**_COMMON[name], **overrides.get(name, {})}
        parser.add_argument(f"--{name}", **kwargs)
