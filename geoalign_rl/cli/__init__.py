"""The ``geoalign`` command line: one entry point, one module per subcommand.

Each subcommand module in this package defines ``register(subparsers)``, which adds its parser and
sets ``func`` to a callable taking the parsed namespace and returning an exit code. Flags shared
across subcommands are added with :func:`geoalign_rl.cli.common.add_common` so they are spelled the
same everywhere (``--task``, ``--num``, ``--out``, ``--preset``, ``--variant``, ``--episodes``,
``--seed``, ``--ckpt``).
"""

from __future__ import annotations

import argparse
import importlib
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
