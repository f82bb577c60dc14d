"""Run-directory bookkeeping: the settings a directory was started with, and what identifies a file.

A run directory (a training run, an ablation, an evaluation) is resumed by rerunning the command
that made it. :func:`pin_settings` writes the settings the first time (JSON, atomically) and refuses
a rerun whose settings differ, naming every setting that does, so a resumed run never mixes two
configurations. :func:`file_sha256` is the digest that says which file (a checkpoint, a weight
file) produced a result.

Example:
    >>> import tempfile
    >>> run = Path(tempfile.mkdtemp())
    >>> refusal = "{dir} holds a run with other settings ({changed} differ): use a new directory"
    >>> pin_settings(run / "run.json", {"lr": 0.1, "steps": 10}, refusal=refusal)
    >>> pin_settings(run / "run.json", {"lr": 0.1, "steps": 10}, refusal=refusal)  # the same: resumes
    >>> pin_settings(run / "run.json", {"lr": 0.2, "steps": 10}, refusal=refusal)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: ... holds a run with other settings (['lr'] differ): use a new directory
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.config import ConfigError

__all__ = ["pin_settings", "file_sha256"]


def pin_settings(path: str | os.PathLike, settings: dict[str, Any], *, refusal: str, indent: int = 1,
                 write: bool = True) -> None:
    """Refuses ``settings`` if ``path`` holds others; writes them to ``path`` when it does not exist yet.

    Args:
        path: the JSON file that pins the settings (``run.json``, ``ablation.json``, ...).
        settings: JSON-able settings, compared as JSON (tuples equal lists).
        refusal: the :class:`~geoalign_rl.config.ConfigError` message when they differ, formatted with
            ``dir`` (the folder of ``path``), ``path`` and ``changed`` (the sorted names that differ).
        indent: the JSON indentation of the written file.
        write: ``False`` only checks (a run that fails to start must not pin its settings).
    """
    path = Path(path)
    settings = json.loads(json.dumps(settings))
    if not path.exists():
        if write:
            atomic_write_text(path, json.dumps(settings, indent=indent))
        return
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path} is not valid JSON ({err}): expected the settings this directory was started with") from err
    if not isinstance(saved, dict):
        raise ConfigError(f"{path} holds a {type(saved).__name__}: expected the settings (a JSON object) this "
                          "directory was started with")
    changed = sorted(k for k in set(saved) | set(settings) if saved.get(k) != settings.get(k))
    if changed:
        raise ConfigError(refusal.format(dir=path.parent, path=path, changed=changed))


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 (hex) of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
