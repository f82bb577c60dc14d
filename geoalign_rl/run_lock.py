"""One writer per run directory: a second training or fine-tuning process on the same directory is refused.

Two processes resuming the same run directory would both write ``checkpoints/last.pt`` and the
metrics, and each would silently overwrite the other's progress. :func:`run_lock` takes an exclusive
``flock`` on ``run_dir/.lock`` for as long as the run is active; the kernel releases it when the
process ends, however it ends, so a crashed run never leaves a stale lock behind.

Example:
    >>> import tempfile
    >>> run = tempfile.mkdtemp()
    >>> with run_lock(run):
    ...     try:
    ...         with run_lock(run):
    ...             pass
    ...     except RunLockedError as error:
    ...         print("refused")
    refused
    >>> with run_lock(run):  # free again once the first holder is done
    ...     pass
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["run_lock", "RunLockedError"]


class RunLockedError(RuntimeError):
    """Another process holds the run directory."""


@contextlib.contextmanager
def run_lock(run_dir: str | os.PathLike) -> Iterator[Path]:
    """Holds an exclusive lock on ``run_dir`` (created if needed) for the ``with`` block."""
    path = Path(run_dir) / ".lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise RunLockedError(
                f"{run_dir} is in use by another process (pid {holder}): wait for it to finish or stop it "
                "before resuming this run; two writers would overwrite each other's checkpoints"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield Path(run_dir)
    finally:
        os.close(fd)  # closing the descriptor releases the lock
