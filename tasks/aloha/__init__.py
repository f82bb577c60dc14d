"""ALOHA geometry suite (MuJoCo): the paper's eight real-world tasks in simulation.

Importing this package registers the ``aloha/`` tasks. The task base is :mod:`.base`; each task is
one module (``transfer_cube.py``, ...) listed in ``TASK_MODULES``.
"""

import importlib

from geoalign_rl.tasks.aloha.base import AlohaTask, make_aloha_task, register_aloha_task

__all__ = ["AlohaTask", "register_aloha_task", "make_aloha_task", "TASK_MODULES"]

# One module per task; add a new task's module here.
TASK_MODULES = (
    "transfer_cube",
    "clear_tape",
    "transparent_bottle",
    "tape_roll_insertion",
    "plate_relations",
)

for _module in TASK_MODULES:
    importlib.import_module(f"geoalign_rl.tasks.aloha.{_module}")
