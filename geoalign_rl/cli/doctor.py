"""``geoalign doctor``: report which render paths, libraries and extras work here."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "doctor",
        help="report render paths (SAPIEN, MuJoCo EGL/OSMesa), torch and optional extras",
        description="Checks this machine and exits non-zero, with a fix-it hint, when a required path is broken.",
    )
    p.add_argument("--only", nargs="+", metavar="CHECK", help="run only these checks")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.doctor import format_table, run_checks

    rows = run_checks(tuple(args.only) if args.only else None)
    print(format_table(rows))
    broken = [r.name for r in rows if r.required and not r.ok]
    if broken:
        print(f"\nbroken required path(s): {', '.join(broken)}; run `bash scripts/setup.sh` and see the fix lines above")
        return 1
    print("\nall required paths work")
    return 0
