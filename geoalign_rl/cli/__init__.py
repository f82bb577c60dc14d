"""The ``geoalign`` command line: one entry point, one module per subcommand.

Each subcommand module in this package defines ``register(subparsers)``, which adds its parser and
sets ``func`` to a callable taking the parsed namespace and returning an exit code. Flags shared
across subcommands are added with :func:`geoalign_rl.cli.common.add_common` so they are spelled the
same everywhere (``--task``, ``--num``, ``--out``, ``--preset``, ``--variant``, ``--episodes``,
``--seed``, ``--ckpt``).

Errors have one style, set here for every subcommand: an expected failure (a bad config or value, a
missing or unreadable file, a full disk, a damaged demonstration store, a checkpoint that does not fit,
a run directory in use) prints ``error: <message>`` as one line on stderr and exits with code 2;
``geoalign --debug ...`` (or ``GEOALIGN_DEBUG=1``) raises it with its traceback instead. Anything
else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

# Subcommand modules, in the order `geoalign --help` lists them.
SUBCOMMANDS = ("doctor", "demo", "geometry", "demos", "tasks", "policy", "train", "finetune", "eval", "ablate", "figures")


def build_parser() -> argparse.ArgumentParser:
    """The full parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="geoalign",
        description="GeoAlign-RL: GEP geometry tokens and state-guided alignment for VLA policies.",
    )
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error instead of one line (also: GEOALIGN_DEBUG=1)")
    parser.add_argument("--threads", type=int, metavar="N",
                        help="torch intra-op threads (default: torch's, one per core). On a machine shared with "
                        "other jobs, 1 is often several times faster than the default (thread hand-offs stall)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"geoalign_rl.cli.{name}").register(sub)
    return parser


def _version() -> str:
    from geoalign_rl import __version__

    return f"geoalign-rl {__version__}"


def main(argv: list[str] | None = None) -> int:
    """Runs ``geoalign`` with ``argv`` (``sys.argv[1:]`` by default) and returns its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        # A group without its action (e.g. `geoalign demos`) prints its own help.
        (getattr(args, "_parser", None) or parser).print_help()
        return 2
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads {args.threads} is invalid: expected at least 1")
        import torch

        torch.set_num_threads(args.threads)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        message = _expected_failure(err)
        if message is None or args.debug or os.environ.get("GEOALIGN_DEBUG", "") not in ("", "0"):
            raise
        print(f"error: {message}", file=sys.stderr)
        return 2


# OSErrors that are the machine's state, not a bug: a full disk, a quota, a read-only file system.
_EXPECTED_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)


def _expected_failure(err: Exception) -> str | None:
    """The one-line message of an expected failure, or None for an error that is a bug."""
    from geoalign_rl.demos.store import DemoStoreError
    from geoalign_rl.run_lock import RunLockedError

    if isinstance(err, KeyError):  # a lookup with a sentence ("unknown task ...: expected ..."), not a bare key
        if not (len(err.args) == 1 and isinstance(err.args[0], str) and " " in err.args[0]):
            return None
        text = err.args[0]
    elif isinstance(err, (ValueError, NotImplementedError, DemoStoreError, RunLockedError, FileNotFoundError,
                          FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError)):
        text = str(err)  # ValueError covers ConfigError and both CheckpointMismatchErrors
    elif isinstance(err, OSError) and err.errno in _EXPECTED_ERRNOS:
        text = str(err)
    else:
        return None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return " ".join(lines) or type(err).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
