"""Atomic file writes: a user's checkpoint, log or table is either the old file or the new one.

Every file and directory the package publishes goes through one of these (one implementation,
several forms):

* :func:`atomic_file` (a ``with`` block) yields a temporary path next to the target and
  ``os.replace``s it over the target when the block ends (atomic on POSIX within one file system).
  If the block raises, or the process is interrupted (Ctrl-C, SIGTERM turned into an exception),
  the temporary file is removed and the target is untouched.
* :func:`atomic_write` does the same around ``write(tmp_path)``; :func:`atomic_write_text` writes a
  string (``fsync=True`` also ``fsync``s it before the rename).
* :func:`atomic_write_stream` hands ``write`` an open binary file instead (``torch.save(obj, f)``,
  which :func:`atomic_torch_save` does): the bytes reach the disk through Python, so a full disk is
  reported as such even when the caller hides it (torch's writer turns it into
  ``RuntimeError: unexpected pos``), and they are ``fsync``ed.
* :func:`atomic_dir` is :func:`atomic_file` for a directory written file by file.
* :func:`partial_dir` names where a directory too big to rebuild is built resumably
  (``.NAME.partial`` beside ``NAME``) before it is renamed to ``NAME`` (the GEP feature cache, a
  sharded RGB-D render).

The temporary is ``.NAME.<random>.tmp`` beside the target, created with the permissions a plain
write gives (the umask's). A full disk or quota raises one ``OSError`` naming the target
(``cannot write PATH: no space left on device``); the CLI prints it as one line.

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
import secrets
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

__all__ = ["atomic_file", "atomic_dir", "atomic_write", "atomic_write_stream", "atomic_write_text", "atomic_torch_save",
           "partial_dir"]

# errnos of a file system with no room left: reported as "cannot write PATH: <reason>"
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[str]:
    """Yields a temporary file path beside ``path`` (parents created) and moves it onto ``path`` when
    the ``with`` body ends; removes it if the body raises.

    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "log.txt"
    >>> with atomic_file(target) as tmp:
    ...     _ = Path(tmp).write_text("done")
    >>> target.read_text()
    'done'
    """
    path = Path(path)
    with _published(path, lambda tmp: os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)),
                     lambda tmp: os.remove(tmp)) as tmp:
        yield str(tmp)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a new empty directory beside ``path`` and renames it to ``path`` when the ``with`` body
    ends (``path`` must not exist, or be empty); removes it and what it holds if the body raises.

    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "dataset"
    >>> with atomic_dir(target) as tmp:
    ...     _ = (tmp / "meta.json").write_text("{}")
    >>> sorted(p.name for p in target.iterdir())
    ['meta.json']
    """
    path = Path(path)
    with _published(path, os.mkdir, lambda tmp: shutil.rmtree(tmp)) as tmp:
        yield tmp


@contextlib.contextmanager
def _published(path: Path, create: Callable[[Path], None], remove: Callable[[Path], None]) -> Iterator[Path]:
    """The one implementation: a fresh temporary beside ``path``, ``os.replace``d onto it at the end."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        while tmp is None:
            tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
            try:
                create(tmp)
            except FileExistsError:
                tmp = None
        yield tmp
        os.replace(tmp, path)
    except BaseException as err:
        if tmp is not None:
            with contextlib.suppress(OSError):
                remove(tmp)
        if isinstance(err, OSError) and err.errno in _NO_SPACE:
            raise _no_space(path, err) from err
        raise


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Calls ``write(tmp_path)`` and moves the result onto ``path`` (parents created)."""
    with atomic_file(path) as tmp:
        write(tmp)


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


def atomic_torch_save(path: str | os.PathLike, obj: Any) -> None:
    """``torch.save(obj)`` to ``path`` through :func:`atomic_write_stream` (fsynced; a full disk is
    one ``OSError`` naming ``path`` and the previous file stays)."""
    import torch

    atomic_write_stream(path, lambda f: torch.save(obj, f))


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


def atomic_write_text(path: str | os.PathLike, text: str, *, fsync: bool = False) -> None:
    """Writes ``text`` to ``path`` atomically; ``fsync=True`` puts it on the disk before the rename
    (a commit point, such as a store's manifest, that must survive a power loss)."""

    def write(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write(text)
            if fsync:
                f.flush()
                os.fsync(f.fileno())

    atomic_write(path, write)


def partial_dir(out: str | os.PathLike) -> Path:
    """Where the directory ``out`` is built resumably before it is renamed to ``out`` (``.NAME.partial`` beside it)."""
    out = Path(out)
    return out.with_name(f".{out.name}.partial")
