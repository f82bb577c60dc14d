"""ManiSkill standard suite: task ids, instructions, cameras and episode budgets.

Importing this package registers the ``maniskill/`` tasks (see :mod:`.standard`).
"""

from geoalign_rl.tasks.maniskill.standard import STANDARD_SUITE, make_maniskill_task

__all__ = ["STANDARD_SUITE", "make_maniskill_task"]
