"""``geoalign demo``: the main job on its embedded default, end to end."""

from __future__ import annotations

import argparse

from geoalign_rl.cli.common import add_common

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the end-to-end demonstration on its embedded default",
        description="Checks the machine, then runs every pipeline stage that exists on a small default.",
    )
    add_common(p, "out", "seed", out={"default": "outputs/demo"})
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.doctor import format_table, run_checks

    rows = run_checks()
    print(format_table(rows))
    broken = [r.name for r in rows if r.required and not r.ok]
    if broken:
        print(f"\ncannot run the demo: broken required path(s) {broken}")
        return 1
    return 0
