"""Import of ManiSkill trajectory files (``.h5`` + ``.json``): replay them to render observations.

ManiSkill's trajectory files (from its motion planners, teleoperation or RL) hold actions and
simulator states but usually no images. :func:`import_maniskill` replays each episode in this
project's env (:func:`geoalign_rl.tasks.make_env`, with every camera of the task, depth and
calibration): reset with the episode's seed, check that the objects start where the file says,
step the actions open loop, and commit the episode if the task is solved at the end (or always,
with ``keep_failed``). Actions recorded in another control mode are first converted with
ManiSkill's ``replay_trajectory -c`` (:func:`geoalign_rl.tasks.maniskill.experts.convert_control_mode`).

Every episode becomes one committed store episode or one recorded failed attempt, with its reason;
episodes whose seed the store already holds are skipped, so an interrupted import resumes. An
import that fails before it recorded anything removes the store directory it created
(:func:`removing_new_empty_store`, also used by the LIBERO importer).

Example:
    >>> read_trajectory_index("missing.h5")
    Traceback (most recent call last):
    ...
    FileNotFoundError: no ManiSkill trajectory metadata at missing.json (expected next to missing.h5)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from geoalign_rl import keys
from geoalign_rl.demos.recording import record_episode
from geoalign_rl.demos.store import MANIFEST, DemoWriter
from geoalign_rl.progress import get_logger, progress

__all__ = ["import_maniskill", "read_trajectory_index", "ImportReport", "removing_new_empty_store"]

log = get_logger("geoalign_rl.demos.import")
# objects must start within this distance (m, quaternion units) of the file's first state
_INITIAL_STATE_TOLERANCE = 1e-3


@dataclasses.dataclass
class ImportReport:
    """What an import did, episode by episode."""

    committed: list[str] = dataclasses.field(default_factory=list)  # store episode names
    failed: list[dict] = dataclasses.field(default_factory=list)  # {"seed", "reason"}
    skipped: list[int] = dataclasses.field(default_factory=list)  # seeds already in the store


def read_trajectory_index(traj_path: str | os.PathLike) -> dict:
    """The ``.json`` metadata next to a ManiSkill ``.h5`` trajectory file."""
    traj_path = Path(traj_path)
    meta = traj_path.with_suffix(".json")
    if not meta.is_file():
        raise FileNotFoundError(f"no ManiSkill trajectory metadata at {meta} (expected next to {traj_path})")
    try:
        index = json.loads(meta.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{meta} is not a ManiSkill trajectory index: it is not valid JSON ({error})") from None
    for field in ("env_info", "episodes"):
        if field not in index:
            raise ValueError(f"{meta} is not a ManiSkill trajectory index: it has no {field!r}")
    return index


@contextlib.contextmanager
def removing_new_empty_store(out: str | os.PathLike) -> Iterator[None]:
    """Removes the store directory ``out`` when the block raises, if the block created it and nothing
    was recorded in it (no committed episode, no attempt): a failed import leaves no empty store.
    Run the importer's ``DemoWriter`` inside the block, so that it is closed first."""
    root = Path(out)
    created = not root.exists()
    try:
        yield
    except BaseException:
        if created and root.is_dir() and _records_nothing(root):
            shutil.rmtree(root, ignore_errors=True)
        raise


def _records_nothing(root: Path) -> bool:
    """Whether the store at ``root`` has no committed episode and no recorded attempt."""
    try:
        manifest = json.loads((root / MANIFEST).read_text())
    except FileNotFoundError:
        return True
    except (OSError, ValueError):  # unreadable: not ours to judge
        return False
    return not manifest.get("episodes") and not manifest.get("attempts")


def _check_hdf5(traj_path: Path) -> None:
    """A one-line error naming ``traj_path`` unless it is an HDF5 file (h5py's own names no file)."""
    import h5py

    if not traj_path.is_file():
        raise FileNotFoundError(f"no ManiSkill trajectory file {traj_path}")
    if not h5py.is_hdf5(traj_path):
        raise ValueError(f"{traj_path} is not an HDF5 file: expected a ManiSkill trajectory .h5 (its .json next to it)")


def _file_control_mode(index: dict) -> str:
    modes = {e.get("control_mode") for e in index["episodes"]} - {None}
    if not modes:
        modes = {index["env_info"]["env_kwargs"].get("control_mode")}
    if len(modes) != 1 or None in modes:
        raise ValueError(f"expected one control mode in the trajectory file: found {sorted(map(str, modes))}")
    return modes.pop()


def import_maniskill(
    traj_path: str | os.PathLike,
    out: str | os.PathLike,
    *,
    task_id: str | None = None,
    control_mode: str | None = None,
    keep_failed: bool = False,
    env=None,
    source: str = "import",
    **env_overrides: Any,
) -> ImportReport:
    """Replays the episodes of ``traj_path`` in this project's env and appends them to store ``out``.

    Args:
        traj_path: a ManiSkill ``.h5`` trajectory file (its ``.json`` next to it).
        out: the store directory (created or resumed).
        task_id: the task to replay in (default ``maniskill/<env_id of the file>``).
        control_mode: the action space to store (default: the task's); converted if the file's differs.
        keep_failed: also commit episodes that do not end in success (``success=False``).
        env: an env to replay in (default: ``make_env(task_id, depth=True, ...)``, closed afterwards).
        source: recorded in each episode's ``extra`` (e.g. ``"motionplanning"``).
        **env_overrides: passed to :func:`geoalign_rl.tasks.make_env` (``cameras``, ``image_size``, ...).
    """
    import h5py

    from geoalign_rl.tasks.registry import get_task

    traj_path = Path(traj_path)
    _check_hdf5(traj_path)
    index = read_trajectory_index(traj_path)
    env_id = index["env_info"]["env_id"]
    task_id = task_id or f"maniskill/{env_id}"
    spec = get_task(task_id)
    if spec.suite != "maniskill" or spec.name != env_id:
        raise ValueError(f"trajectory file {traj_path} is for ManiSkill {env_id!r}: task_id={task_id!r} does not match")
    target = control_mode or (env.config.control_mode if env is not None else spec.control_mode)
    report = ImportReport()
    with removing_new_empty_store(out), DemoWriter(out) as writer:
        tried = writer.attempted_seeds(task_id)
        wanted = [e for e in index["episodes"] if int(e["episode_seed"]) not in tried]
        report.skipped = [int(e["episode_seed"]) for e in index["episodes"] if int(e["episode_seed"]) in tried]
        if not wanted:
            return report
        with tempfile.TemporaryDirectory(prefix="geoalign-import-") as scratch:
            replay_path, replay_index = traj_path, index
            if _file_control_mode(index) != target:
                from geoalign_rl.tasks.maniskill.experts import convert_control_mode

                log.info("converting %s from %s to %s", traj_path.name, _file_control_mode(index), target)
                # ManiSkill writes the converted file next to its input: link the input into scratch space
                linked = Path(scratch) / traj_path.name
                linked.symlink_to(traj_path.resolve())
                linked.with_suffix(".json").symlink_to(traj_path.with_suffix(".json").resolve())
                replay_path = convert_control_mode(linked, target)
                replay_index = read_trajectory_index(replay_path)
            converted = {int(e["episode_seed"]): e for e in replay_index["episodes"]}
            longest = max((int(e["elapsed_steps"]) for e in converted.values()), default=1)
            own_env = env is None
            if own_env:
                from geoalign_rl.tasks import make_env

                budget = max(spec.max_episode_steps, longest + 1)
                env_overrides = {"depth": True, "max_episode_steps": budget, **env_overrides}
                env = make_env(task_id, control_mode=target, **env_overrides)
            def fail(seed: int, reason: str) -> None:
                writer.record_attempt(task_id, seed, False, reason)
                report.failed.append({"seed": seed, "reason": reason})

            try:
                with h5py.File(replay_path, "r") as h5:
                    for ep in progress(wanted, desc=f"replay {env_id}"):
                        seed = int(ep["episode_seed"])
                        conv = converted.get(seed)
                        if conv is None:
                            fail(seed, f"control-mode conversion to {target} did not solve the task")
                            continue
                        group = h5[f"traj_{conv['episode_id']}"]
                        start_error = _initial_state_error(env, group, seed)
                        if not keep_failed and start_error is not None and start_error > _INITIAL_STATE_TOLERANCE:
                            fail(seed, f"reset(seed={seed}) does not reproduce the file's initial state "
                                       f"(error {start_error:.3g})")
                            continue
                        frames, success = record_episode(env, seed, actions=torch.from_numpy(group["actions"][:]))
                        if not success and not keep_failed:
                            fail(seed, "replayed actions did not solve the task")
                            continue
                        info = writer.add_episode(
                            frames,
                            task=task_id,
                            seed=seed,
                            success=success,
                            instruction=getattr(env, "instruction", spec.instruction),
                            extra={"source": source, "file": str(traj_path), "episode_id": int(ep["episode_id"]),
                                   "control_mode": target, "source_control_mode": _file_control_mode(index)},
                        )
                        report.committed.append(info.name)
            finally:
                if own_env:
                    env.close()
    return report


def _initial_state_error(env, group, seed: int) -> float | None:
    """Max difference between the file's first object states and the env's after ``reset(seed)``.

    Only actors (objects) are compared: the robot may differ in name (``panda`` vs
    ``panda_wristcam``) while its joints start at the same pose. ``None`` when the env cannot
    report its simulator state or the file has no states.
    """
    if not hasattr(env, "get_sim_state") or "env_states" not in group or "actors" not in group["env_states"]:
        return None
    env.reset(_seed_td(seed))
    state = env.get_sim_state().get("actors", {})
    errors = []
    for name, data in group["env_states"]["actors"].items():
        if name in state:
            mine = torch.as_tensor(state[name]).reshape(-1)[:7].float()  # position + quaternion
            theirs = torch.from_numpy(data[0]).reshape(-1)[:7].float()
            q = min((mine[3:] - theirs[3:]).abs().max(), (mine[3:] + theirs[3:]).abs().max())  # q ~ -q
            errors.append(max(float((mine[:3] - theirs[:3]).abs().max()), float(q)))
    return max(errors) if errors else None


def _seed_td(seed: int):
    from tensordict import TensorDict

    return TensorDict({keys.SEED: torch.tensor([int(seed)])}, batch_size=[])
