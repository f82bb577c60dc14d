"""Logging and progress-bar conventions.

* :func:`get_logger` gives a ``logging.Logger`` under the ``geoalign_rl`` namespace with one format
  (``time level name: message``), configured once; ``GEOALIGN_LOG_LEVEL`` sets the level.
* :func:`progress` wraps :mod:`tqdm` with the project's defaults: it writes to stderr, hides itself
  when stderr is not a terminal (CI logs stay readable) unless ``GEOALIGN_PROGRESS=1``, and shows
  metrics passed to ``bar.set_postfix``.

Example:
    >>> log = get_logger("geoalign_rl.example")
    >>> log.name
    'geoalign_rl.example'
    >>> sum(progress(range(3), desc="count"))
    3
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Iterable
from typing import Any, TypeVar

from tqdm.auto import tqdm

__all__ = ["get_logger", "progress"]

T = TypeVar("T")
_CONFIGURED = False


def get_logger(name: str = "geoalign_rl") -> logging.Logger:
    """The project's logger ``name`` (configure the root ``geoalign_rl`` logger once)."""
    global _CONFIGURED
    if not _CONFIGURED:
        root = logging.getLogger("geoalign_rl")
        if not root.handlers:
            handler = logging.StreamHandler(sys.stderr)
            handler.setFormatter(
                logging.Formatter("%(asctime)s %(levelname).1s %(name)s: %(message)s", "%H:%M:%S")
            )
            root.addHandler(handler)
        root.setLevel(os.environ.get("GEOALIGN_LOG_LEVEL", "INFO").upper())
        root.propagate = False
        _CONFIGURED = True
    return logging.getLogger(name)


def progress(
    iterable: Iterable[T] | None = None, *, desc: str = "", total: int | None = None, enabled: bool = True, **kwargs: Any
) -> "tqdm[T]":
    """A tqdm bar with the project's defaults (see the module docstring); ``enabled=False`` hides it."""
    force = os.environ.get("GEOALIGN_PROGRESS")
    disable = None if force is None else force in ("0", "false", "")
    if not enabled:
        disable = True
    return tqdm(iterable, desc=desc, total=total, file=sys.stderr, disable=disable, dynamic_ncols=True, **kwargs)
