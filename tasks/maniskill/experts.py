"""Experts for the ManiSkill standard suite: ManiSkill's own motion planners, run in a subprocess.

ManiSkill ships a motion-planning solution (``mani_skill.examples.motionplanning.panda``, mplib)
for every task of the suite. mplib 0.1.1 (the version mani-skill 3.0.1 pins) segfaults under
numpy 2, which the rest of the stack needs, so the planner runs in its own Python process with a
numpy 1.26 overlay first on ``PYTHONPATH`` (``<venv>/overlays/numpy1``, made by
``scripts/setup.sh``; ``GEOALIGN_NUMPY1_OVERLAY`` points elsewhere). The planner records
``pd_joint_pos`` actions in ManiSkill's trajectory format (``.h5`` + ``.json``);
:func:`convert_control_mode` turns them into the policy's control mode with ManiSkill's
``replay_trajectory -c`` (which keeps only conversions that still solve the task), and
:func:`geoalign_rl.demos.import_maniskill` replays them in the project's env to render and store
observations. Only successful demonstrations are kept; every attempt is counted.

Success rates over 50 seeds are in ``tasks/README.md`` (``benchmarks/expert_success.py``): 88-100%
for PickCube, StackCube, PushCube, PullCube and LiftPegUpright; **below the 80% bar** for the two
insertion tasks, PegInsertionSide-v1 (58% after conversion to ``pd_ee_delta_pose``, 70% planned) and
PlugCharger-v1 (34%, 56% planned), with their causes documented there. A collection simply tries
more seeds for them (every attempt is counted in the store's manifest).

Example:
    >>> sorted(PLANNER_TASKS)[:3]
    ['LiftPegUpright-v1', 'PegInsertionSide-v1', 'PickCube-v1']
    >>> MotionPlanningExpert("PushT-v1")
    Traceback (most recent call last):
    ...
    ValueError: no ManiSkill motion planner for env_id='PushT-v1': expected one of ['LiftPegUpright-v1', 'PegInsertionSide-v1', 'PickCube-v1', 'PlugCharger-v1', 'PullCube-v1', 'PushCube-v1', 'StackCube-v1']
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Sequence

__all__ = [
    "PLANNER_TASKS",
    "PlanAttempt",
    "PlannerRun",
    "MotionPlanningExpert",
    "convert_control_mode",
    "numpy1_overlay",
]

# Suite tasks with a ManiSkill motion-planning solution (all seven of the standard suite).
PLANNER_TASKS = frozenset(
    {
        "PickCube-v1",
        "StackCube-v1",
        "PushCube-v1",
        "PullCube-v1",
        "LiftPegUpright-v1",
        "PegInsertionSide-v1",
        "PlugCharger-v1",
    }
)
_WORKER = Path(__file__).with_name("_planner_worker.py")


@dataclasses.dataclass
class PlanAttempt:
    """One planner attempt: the seed, whether the executed plan solved the task, why not."""

    seed: int
    success: bool
    length: int = 0  # steps of the executed plan
    reason: str = ""


@dataclasses.dataclass
class PlannerRun:
    """What one planner subprocess produced."""

    env_id: str
    traj_path: Path | None  # ManiSkill .h5 of the successful plans (None when there are none)
    attempts: list[PlanAttempt]

    @property
    def success_rate(self) -> float:
        return sum(a.success for a in self.attempts) / max(len(self.attempts), 1)


def numpy1_overlay() -> Path:
    """The numpy 1.x overlay directory for mplib, or a clear error on how to make it."""
    path = Path(os.environ.get("GEOALIGN_NUMPY1_OVERLAY", Path(sys.prefix) / "overlays" / "numpy1"))
    if not (path / "numpy" / "__init__.py").is_file():
        raise RuntimeError(
            f"the numpy 1.x overlay for ManiSkill's motion planners is missing at {path}: run "
            f"scripts/setup.sh, or `pip install --target {path} --no-deps numpy==1.26.4` "
            "(or set GEOALIGN_NUMPY1_OVERLAY to such a directory)"
        )
    return path


class MotionPlanningExpert:
    """ManiSkill's motion-planning solution for ``env_id``, run in a numpy-1 subprocess.

    Args:
        env_id: a ManiSkill id in :data:`PLANNER_TASKS`.
        timeout_s: wall-clock limit of one :meth:`run` (raises ``TimeoutError`` past it).
    """

    control_mode = "pd_joint_pos"  # what the planner records

    def __init__(self, env_id: str, timeout_s: float = 3600.0) -> None:
        if env_id not in PLANNER_TASKS:
            raise ValueError(f"no ManiSkill motion planner for env_id={env_id!r}: expected one of {sorted(PLANNER_TASKS)}")
        self.env_id = env_id
        self.timeout_s = float(timeout_s)

    def run(self, seeds: Sequence[int], out_dir: str | os.PathLike, name: str = "plans") -> PlannerRun:
        """Plans and executes one episode per seed; records the successful ones to ``out_dir/name.h5``."""
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("seeds is empty: expected at least one seed")
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(numpy1_overlay()), *filter(None, [env.get("PYTHONPATH")])])
        cmd = [sys.executable, str(_WORKER), self.env_id, str(out_dir), name, *map(str, seeds)]
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"motion planner for {self.env_id} ran past {self.timeout_s:.0f} s on seeds {seeds}") from None
        attempts, fatal = [], None
        for line in proc.stdout.splitlines():
            if not line.startswith("{"):
                continue
            record = json.loads(line)
            if "fatal" in record:
                fatal = record["fatal"]
            else:
                attempts.append(PlanAttempt(**record))
        if fatal or proc.returncode != 0:
            tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
            raise RuntimeError(
                f"motion planner for {self.env_id} failed (exit code {proc.returncode}): {fatal or ''}\n{tail}"
            )
        done = {a.seed for a in attempts}
        missing = [s for s in seeds if s not in done]
        if missing:
            raise RuntimeError(f"motion planner for {self.env_id} gave no result for seeds {missing}")
        h5 = out_dir / f"{name}.h5"
        ok = any(a.success for a in attempts)
        return PlannerRun(self.env_id, h5 if ok and h5.is_file() else None, attempts)


def convert_control_mode(traj_path: str | os.PathLike, control_mode: str, timeout_s: float = 3600.0) -> Path:
    """Converts a ManiSkill trajectory file to ``control_mode`` with ``replay_trajectory -c``.

    ManiSkill keeps only episodes whose converted actions still solve the task; compare the
    seeds of the returned file's ``.json`` with the input's to count the losses.

    Returns:
        The converted ``.h5`` (next to the input, ManiSkill's naming).
    """
    traj_path = Path(traj_path)
    if not traj_path.is_file():
        raise FileNotFoundError(f"no trajectory file at {traj_path}")
    cmd = [
        sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(traj_path),
        "-c", control_mode, "-o", "none", "-b", "physx_cpu", "--save-traj",
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise TimeoutError(f"converting {traj_path} to {control_mode} ran past {timeout_s:.0f} s") from None
    out = traj_path.with_name(f"{traj_path.stem}.none.{control_mode}.physx_cpu.h5")
    if proc.returncode != 0 or not out.is_file():
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise RuntimeError(f"converting {traj_path} to {control_mode} failed (exit code {proc.returncode}):\n{tail}")
    return out
