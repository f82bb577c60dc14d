"""Atomic file writes: a user's checkpoint, log or table is either the old file or the new one.

:func:`atomic_write` hands a temporary path next to the target to ``write``, then ``os.replace``s
it over the target (atomic on POSIX within one file system). If ``write`` raises, or the process is
interrupted, the temporary file is removed and the target is untouched.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> target = Path(tempfile.mkdtemp()) / "sub" / "table.md"
    >>> atomic_write_text(target, "| a |\\n")
    >>> target.read_text()
    '| a |\\n'
    >>> def broken(tmp):
    ...     Path(tmp).write_text("half")
    ...     raise OSError("disk full")
    >>> try:
    ...     atomic_write(target, broken)
    ... except OSError:
    ...     pass
    >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
    ('| a |\\n', ['table.md'])
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text"]


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Calls ``write(tmp_path)`` and moves the result onto ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
