"""LIBERO's demonstration HDF5 files (robomimic layout) into the project's demonstration store.

LIBERO's ``scripts/create_dataset.py`` writes one file per task, ``<task name>_demo.hdf5``::

    data.attrs["problem_info"]              JSON: problem_name, domain_name, language_instruction
    data.attrs["macros_image_convention"]   "opengl" (images bottom row first, LIBERO's default) or "opencv"
    data/demo_N/actions                     float [T, 7]  delta eef pose + gripper (-1 open, +1 close)
    data/demo_N/obs/agentview_rgb           uint8 [T, H, W, 3]   (128 x 128 in LIBERO's release)
    data/demo_N/obs/eye_in_hand_rgb         uint8 [T, H, W, 3]
    data/demo_N/obs/ee_pos                  [T, 3]   robot0_eef_pos
    data/demo_N/obs/ee_ori                  [T, 3]   quat2axisangle(robot0_eef_quat)
    data/demo_N/obs/gripper_states          [T, 2]   robot0_gripper_qpos
    data/demo_N/obs/joint_states            [T, 7]   (not stored: the env's state is 8-D)
    data/demo_N/rewards, dones              [T]      (the last step is 1)

Each ``demo_N`` becomes one store episode of task ``<suite>/<task name>`` (from the file name, or
given), with the cameras renamed to the env's (``agentview``, ``robot0_eye_in_hand``), images
turned the way :class:`~geoalign_rl.envs.libero.LiberoEnv` serves them (``image_flip``, right side
up by default) and resized to ``image_size``, the state in the env's 8-D layout
(:data:`~geoalign_rl.envs.libero.STATE_LAYOUT`) and the actions as they are. The served
instruction is the registry's (LIBERO's ``task.language``, what the env serves at evaluation); the
file's own ``language_instruction`` (from the BDDL file, which can differ) is kept in each
episode's ``extra``. A rerun skips demos already in the store. No LIBERO import is needed.

Command: ``geoalign demos import --format libero libero_spatial/*_demo.hdf5 --out STORE``
(``--image-size 224`` for the paper's resolution).

Example:
    >>> import tempfile, numpy as np
    >>> from geoalign_rl.demos.store import DemoStore
    >>> root = tempfile.mkdtemp()
    >>> path = write_libero_hdf5(f"{root}/pick_up_the_alphabet_soup_and_place_it_in_the_basket_demo.hdf5",
    ...     [np.zeros((3, 16, 16, 3), np.uint8)], [np.zeros((3, 16, 16, 3), np.uint8)], [np.zeros((3, 8))],
    ...     [np.zeros((3, 7))], "pick the alphabet soup and place it in the basket")
    >>> report = import_libero_hdf5([path], f"{root}/store", image_size=8)
    >>> report.committed, DemoStore(f"{root}/store").episode_info(0).task
    (['episode_000000'], 'libero_object/pick_up_the_alphabet_soup_and_place_it_in_the_basket')
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_file
from geoalign_rl.demos.store import DemoWriter
from geoalign_rl.envs.schema import as_image_size

__all__ = ["import_libero_hdf5", "read_libero_demo", "libero_task_of_file", "write_libero_hdf5", "LiberoImportReport", "CAMERA_DATASETS"]

# env camera name -> the file's dataset under obs/
CAMERA_DATASETS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}
_DEMO = re.compile(r"^demo_(\d+)$")


@dataclasses.dataclass
class LiberoImportReport:
    """What an import did: committed episode names, demos skipped as already stored, per file."""

    committed: list[str] = dataclasses.field(default_factory=list)
    skipped: list[str] = dataclasses.field(default_factory=list)  # "<file>:demo_N"


def libero_task_of_file(path: str | os.PathLike) -> str:
    """The registry task id of a LIBERO demo file, from its name ``<task name>_demo.hdf5``.

    >>> libero_task_of_file("/data/libero_goal/open_the_middle_drawer_of_the_cabinet_demo.hdf5")
    'libero_goal/open_the_middle_drawer_of_the_cabinet'
    """
    from geoalign_rl.tasks.libero import LIBERO_TASK_NAMES

    name = Path(path).name
    name = re.sub(r"_demo\.(hdf5|h5)$", "", name)
    suites = [s for s, names in LIBERO_TASK_NAMES.items() if name in names]  # task names are unique
    if not suites:
        raise ValueError(
            f"cannot tell the LIBERO task of {path}: expected a file named '<task name>_demo.hdf5' with a task of "
            f"{sorted(LIBERO_TASK_NAMES)} (see `geoalign tasks list`), or pass the task id"
        )
    return f"{suites[0]}/{name}"


def _resize(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """uint8 ``[T, 3, H, W]`` -> uint8 ``[T, 3, h, w]`` (antialiased bilinear; unchanged at the same size)."""
    if tuple(images.shape[-2:]) == size:
        return images
    out = torch.nn.functional.interpolate(images.float(), size=size, mode="bilinear", antialias=True, align_corners=False)
    return out.round().clamp(0, 255).to(torch.uint8)


def read_libero_demo(group, *, image_size: tuple[int, int], image_flip: str = "vertical",
                     image_convention: str = "opengl", cameras: Sequence[str] = tuple(CAMERA_DATASETS)) -> TensorDict:
    """One ``data/demo_N`` h5py group as store frames (batch ``[T]``) in the env's schema."""
    from geoalign_rl.envs.libero import flip_image, libero_state

    obs = group["obs"]
    actions = np.asarray(group["actions"][()], dtype=np.float32)
    length = actions.shape[0]
    if actions.ndim != 2 or actions.shape[1] != 7:
        raise ValueError(f"{group.name}/actions has shape {actions.shape}: expected [T, 7]")
    if "ee_ori" in obs:
        pos, ori = obs["ee_pos"][()], obs["ee_ori"][()]
    elif "ee_states" in obs:
        ee = obs["ee_states"][()]
        pos, ori = ee[:, :3], ee[:, 3:6]
    else:
        raise ValueError(f"{group.name}/obs has neither ee_pos/ee_ori nor ee_states: got {sorted(obs)}")
    state = np.stack([libero_state(p, o, g) for p, o, g in zip(pos, ori, obs["gripper_states"][()])])
    if image_convention not in ("opengl", "opencv"):
        raise ValueError(f"macros_image_convention={image_convention!r} is invalid: expected 'opengl' or 'opencv'")
    frames = {keys.STATE: torch.from_numpy(state), keys.ACTION: torch.from_numpy(actions)}
    for cam in cameras:
        if cam not in CAMERA_DATASETS:
            raise ValueError(f"camera {cam!r} is not in LIBERO's demo files: expected one of {tuple(CAMERA_DATASETS)}")
        if CAMERA_DATASETS[cam] not in obs:
            raise ValueError(f"{group.name}/obs/{CAMERA_DATASETS[cam]} is missing: got {sorted(obs)}")
        raw = np.asarray(obs[CAMERA_DATASETS[cam]][()])  # [T, H, W, 3]
        if raw.dtype != np.uint8 or raw.ndim != 4 or raw.shape[-1] != 3 or raw.shape[0] != length:
            raise ValueError(f"{group.name}/obs/{CAMERA_DATASETS[cam]} is {raw.dtype} {raw.shape}: expected uint8 [{length}, H, W, 3]")
        if image_convention == "opencv":  # stored right side up: back to robosuite's raw OpenGL order
            raw = raw[:, ::-1]
        turned = np.ascontiguousarray(flip_image(raw.transpose(1, 2, 0, 3), image_flip).transpose(2, 3, 0, 1))  # [T, 3, H, W]
        frames[keys.image_key(cam)] = _resize(torch.from_numpy(turned), image_size)
    rewards = np.asarray(group["rewards"][()], dtype=np.float32) if "rewards" in group else np.zeros(length, np.float32)
    if "dones" in group:
        dones = np.asarray(group["dones"][()]).astype(bool)
    else:
        dones = np.arange(length) == length - 1
    dones[-1] = True  # a demo ends where its file ends
    frames[("next", keys.REWARD)] = torch.from_numpy(rewards).reshape(length, 1)
    frames[("next", keys.DONE)] = torch.from_numpy(dones).reshape(length, 1)
    frames[("next", keys.TERMINATED)] = torch.from_numpy(dones).reshape(length, 1)
    frames[("next", keys.TRUNCATED)] = torch.zeros(length, 1, dtype=torch.bool)
    frames[("next", keys.SUCCESS)] = torch.from_numpy(dones).reshape(length, 1)  # LIBERO keeps successful demos only
    return TensorDict(frames, batch_size=[length])


def import_libero_hdf5(
    files: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    task_id: str | None = None,
    image_size: int | Sequence[int] = 128,
    image_flip: str = "vertical",
    cameras: Sequence[str] = tuple(CAMERA_DATASETS),
) -> LiberoImportReport:
    """Appends every ``demo_N`` of LIBERO demo ``files`` to store ``out`` (resumable).

    Args:
        files: LIBERO ``*_demo.hdf5`` files.
        out: the store directory (created or resumed).
        task_id: the task of every file (default: from each file's name).
        image_size: stored image size, int or ``(H, W)`` (the policy's; LIBERO stores 128 x 128).
        image_flip: as :class:`~geoalign_rl.envs.libero.LiberoConfig.image_flip` of the env the
            policy will run in (``vertical``: right side up).
        cameras: cameras to store, env names (``agentview``, ``robot0_eye_in_hand``).
    """
    import h5py

    from geoalign_rl.tasks.registry import get_task

    from geoalign_rl.demos.maniskill_import import removing_new_empty_store

    size = as_image_size(image_size)
    report = LiberoImportReport()
    # a failed import that committed nothing removes the store it created
    with removing_new_empty_store(out), DemoWriter(out, metadata={"source": "libero_hdf5", "image_flip": image_flip}) as writer:
        done = {(e.extra.get("file_name"), e.extra.get("demo")) for e in writer.episodes}
        for path in map(Path, files):
            task = task_id or libero_task_of_file(path)
            spec = get_task(task)
            if not path.is_file():
                raise FileNotFoundError(f"no LIBERO demo file {path}")
            try:
                h5 = h5py.File(path, "r")
            except OSError as error:
                raise ValueError(f"{path} is not a readable HDF5 file ({error})") from error
            with h5:
                if "data" not in h5:
                    raise ValueError(f"{path} has no 'data' group: expected LIBERO's robomimic layout (data/demo_N/...)")
                data = h5["data"]
                problem = json.loads(data.attrs.get("problem_info", "{}"))
                convention = data.attrs.get("macros_image_convention", "opengl")
                convention = convention.decode() if isinstance(convention, bytes) else str(convention)
                demos = sorted((k for k in data if _DEMO.match(k)), key=lambda k: int(_DEMO.match(k).group(1)))
                if not demos:
                    raise ValueError(f"{path}: no demo_N groups under data/ (got {sorted(data)})")
                for demo in demos:
                    if (path.name, demo) in done:
                        report.skipped.append(f"{path.name}:{demo}")
                        continue
                    frames = read_libero_demo(data[demo], image_size=size, image_flip=image_flip,
                                              image_convention=convention, cameras=cameras)
                    info = writer.add_episode(
                        frames,
                        task=task,
                        seed=int(_DEMO.match(demo).group(1)),
                        success=True,
                        instruction=spec.instruction,
                        extra={"source": "libero_hdf5", "file_name": path.name, "demo": demo,
                               "file_instruction": problem.get("language_instruction", ""), "image_flip": image_flip},
                    )
                    report.committed.append(info.name)
    return report


def write_libero_hdf5(path, agentview, eye_in_hand, states, actions, instruction: str, *, image_convention: str = "opengl"):
    """Writes a small file in LIBERO's layout (tests and examples): per demo, images ``[T, H, W, 3]``,
    the 8-D states (``ee_pos``, ``ee_ori``, ``gripper_states``) and the ``[T, 7]`` actions."""
    import h5py

    path = Path(path)
    with atomic_file(path) as tmp, h5py.File(tmp, "w") as h5:
        data = h5.create_group("data")
        data.attrs["problem_info"] = json.dumps({"problem_name": "libero_tabletop_manipulation", "language_instruction": instruction})
        data.attrs["macros_image_convention"] = image_convention
        for i, (a, e, s, u) in enumerate(zip(agentview, eye_in_hand, states, actions)):
            demo = data.create_group(f"demo_{i}")
            obs = demo.create_group("obs")
            obs["agentview_rgb"], obs["eye_in_hand_rgb"] = a, e
            s = np.asarray(s)
            obs["ee_pos"], obs["ee_ori"], obs["gripper_states"] = s[:, :3], s[:, 3:6], s[:, 6:8]
            obs["joint_states"] = np.zeros((len(s), 7))
            demo["actions"] = np.asarray(u)
            rewards = np.zeros(len(u), np.uint8)
            rewards[-1] = 1
            demo["rewards"], demo["dones"] = rewards, rewards
    return path
