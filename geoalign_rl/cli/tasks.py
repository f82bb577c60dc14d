"""``geoalign tasks list``: the registered task ids with instruction, cameras and episode budget."""

from __future__ import annotations

import argparse

__all__ = ["register", "format_tasks"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tasks",
        help="list the registered tasks",
        description="Task ids (maniskill/<EnvId>, aloha/<name>) and what each serves.",
    )
    p.set_defaults(func=None, _parser=p)
    actions = p.add_subparsers(dest="tasks_command", metavar="ACTION")
    lst = actions.add_parser(
        "list",
        help="print every task id with its instruction, cameras and episode budget",
        description="Prints every registered task id with its instruction, cameras and episode budget.",
    )
    lst.add_argument("--suite", choices=("maniskill", "aloha"), help="only this suite's tasks")
    lst.set_defaults(func=run_list)


def format_tasks(specs) -> str:
    """One block per task: id, budget and cameras, then the instruction.

    >>> from geoalign_rl.tasks.registry import get_task
    >>> print(format_tasks([get_task("maniskill/PickCube-v1")]))
    maniskill/PickCube-v1  budget=100  control=pd_ee_delta_pose  cameras=base_camera,hand_camera
        pick up the red cube and move it to the green goal
    """
    lines = []
    for s in specs:
        lines.append(f"{s.id}  budget={s.max_episode_steps}  control={s.control_mode}  cameras={','.join(s.cameras)}")
        lines.append(f"    {s.instruction}")
    return "\n".join(lines)


def run_list(args: argparse.Namespace) -> int:
    from geoalign_rl.tasks.registry import list_tasks

    specs = list_tasks(args.suite)
    print(format_tasks(specs))
    print(f"\n{len(specs)} task(s)")
    return 0
