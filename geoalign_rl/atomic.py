"""Atomic file writes: a user's checkpoint, log or table is either the old file or the new one.

:func:`atomic_write` hands a temporary path next to the target to ``write``, then ``os.replace``s
it over the target (atomic on POSIX within one file system). If ``write`` raises, or the process is
interrupted, the temporary file is removed and the target is untouched.
:func:`atomic_write_stream` hands ``write`` an open binary file instead (``torch.save(obj, f)``):
the bytes reach the disk through Python, so a full disk is reported as such even when the caller
hides it (torch's writer turns it into ``RuntimeError: unexpected pos``), and they are ``fsync``ed.
A full disk or quota raises one ``OSError`` naming the target (``cannot write PATH: no space left
on device``); the CLI prints it as one line.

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

import contextlib
import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_stream", "atomic_write_text"]

# errnos of a file system with no room left: reported as "cannot write PATH: <reason>"
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Calls ``write(tmp_path)`` and moves the result onto ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.close(fd)
        write(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if isinstance(err, OSError) and err.errno in _NO_SPACE:
            raise _no_space(path, err) from err
        raise


def atomic_write_stream(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Calls ``write(f)`` with a binary file open for writing and moves the result onto ``path``.

    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "blob.bin"
    >>> atomic_write_stream(target, lambda f: f.write(b"abc"))
    >>> target.read_bytes()
    b'abc'
    """

    def write_synced(tmp: str) -> None:
        with open(tmp, "wb") as raw:
            f = _WriteErrorRecorder(raw)
            try:
                write(f)
                raw.flush()
                os.fsync(raw.fileno())
            except BaseException as err:
                if isinstance(err, Exception) and f.error not in (None, err):  # a write error the caller turned into another
                    raise f.error from err
                raise

    atomic_write(path, write_synced)


class _WriteErrorRecorder:
    """A writable binary file over ``raw`` that remembers the first ``OSError`` its writes raised."""

    def __init__(self, raw: BinaryIO) -> None:
        self.raw, self.error = raw, None

    def write(self, data) -> int:
        try:
            return self.raw.write(data)
        except OSError as err:
            self.error = self.error or err
            raise

    def flush(self) -> None:
        try:
            self.raw.flush()
        except OSError as err:
            self.error = self.error or err
            raise

    def tell(self) -> int:
        return self.raw.tell()


def _no_space(path: Path, err: OSError) -> OSError:
    """``OSError(errno, "cannot write PATH: no space left on device")``, one line naming the target."""
    return OSError(err.errno, f"cannot write {path}: {os.strerror(err.errno).lower()} "
                              "(the previous file, if any, is unchanged)")


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
