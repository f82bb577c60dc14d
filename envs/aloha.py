"""ALOHA bimanual (two ViperX 300 arms) on gym-aloha's MJCF, as a TorchRL environment.

The robot, table, lights and cameras come from the ``gym-aloha`` package's assets (its
``bimanual_viperx_*`` models without their task objects); a task
(:class:`geoalign_rl.tasks.aloha.base.AlohaTask`) adds its objects to that model and defines the
episode initialization, success, and reward.

**Cameras.** ``cam_high``, ``cam_left_wrist``, ``cam_right_wrist`` (the paper's three views) are
gym-aloha's ``top``, ``left_wrist`` and ``right_wrist``; the model's other cameras (``angle``,
``front_close``, ``left_pillar``, ``right_pillar``) are served under their own names.

**State layout (14-D, the paper's).** ``left_waist, left_shoulder, left_elbow, left_forearm_roll,
left_wrist_angle, left_wrist_rotate`` (rad), ``left_gripper`` (normalized finger opening, 0 closed
.. 1 open), then the same seven for the right arm. With ``oracle=True`` the state also holds the
pose of every task object (each free joint's ``x, y, z, qw, qx, qy, qz`` and its yaw as
``cos, sin`` of 1, 2 and 4 times it, named ``oracle/<joint>/<coordinate>``; only ``x, y, z`` for
the objects a task declares ``axisymmetric``, a plate or a ring, whose yaw says nothing): privileged
information for state-only policies, which tells the control problem apart from the perception problem.
``oracle_tcp=True`` (with ``oracle``) appends each arm's tool centre point after them, the point between
its fingertips 13.5 cm out along the gripper link's x axis (``oracle/tcp_<side>/<x, y, z>``, metres):
forward kinematics of the joints, which ManiSkill's state carries as its TCP pose, so that where a
gripper is relative to an object is a difference of two state entries instead of a function the
policy must learn.

**Control rate.** gym-aloha keeps MuJoCo's default 2 ms physics timestep and controls at 50 Hz
(10 substeps, ``DT = 0.02``). This env controls at the paper's **20 Hz** by default (25 substeps of
2 ms per step); ``control_hz=50`` reproduces gym-aloha's rate.

**Actions** (``control_mode``):

* ``joint_pos`` (default, 14-D): absolute joint positions, laid out like the state (arm joints in
  rad, gripper normalized 0 closed .. 1 open). The paper's policy predicts relative arm-joint
  deltas and absolute grippers; its postprocessor adds the deltas to the current state before the
  env sees them. Position actuators clamp to their control ranges; actions are not clipped here
  (gym-aloha's declared ``Box(-1, 1, (14,))`` is wrong and is not used).
* ``ee_mocap`` (16-D): per arm, the target position (3, m) and orientation quaternion (4, w x y z;
  normalized here) of the mocap body welded to the gripper, then the normalized gripper command.
  On MuJoCo >= 3 the weld keeps the reference configuration's offset, so the mocap frame is a
  tool centre point 13.5 cm ahead of ``gripper_link`` (:meth:`AlohaEnv.tcp_pose` reads the current
  one; episodes start with the mocaps there, so a zero-motion action holds the arms still). This is
  the end-effector sim the original ALOHA work scripts demonstrations in; replay the recorded joint
  positions in ``joint_pos``. The welds also need their torque scale raised
  (``model.eq_data[:, 10] = 10.0``) for the gripper to follow the mocap: ``mocap_torque_scale``.

Example:
    >>> from geoalign_rl.tasks.aloha.transfer_cube import TransferCube
    >>> env = AlohaEnv(TransferCube(), AlohaConfig(image_size=(32, 32), max_episode_steps=2))
    >>> env.state_layout[:2], env.n_substeps, env.action_dim
    (('left_waist', 'left_shoulder'), 25, 14)
    >>> env.rollout(2)["next", "observation", "state"].shape
    torch.Size([2, 14])
    >>> env.close()
"""

from __future__ import annotations

import importlib.util
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from geoalign_rl.config import check
from geoalign_rl.envs.mujoco import MujocoConfig, MujocoEnv, import_mujoco

__all__ = ["AlohaConfig", "AlohaEnv", "ALOHA_CAMERAS", "ALOHA_STATE_LAYOUT", "CONTROL_MODES", "ORACLE_COORDINATES",
           "TCP_OFFSET", "aloha_assets_dir", "pose_bodies", "tcp_position"]

# The paper's three views -> gym-aloha's camera names.
ALOHA_CAMERAS = {"cam_high": "top", "cam_left_wrist": "left_wrist", "cam_right_wrist": "right_wrist"}
_ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
ALOHA_STATE_LAYOUT = tuple(
    f"{side}_{j}" for side in ("left", "right") for j in (*_ARM_JOINTS, "gripper")
)
CONTROL_MODES = ("joint_pos", "ee_mocap")
# A free joint's qpos (position, quaternion w x y z), then its yaw (heading about the table's z
# axis) as harmonics cos/sin(k yaw) for k = 1, 2, 4: a box's grasp follows its yaw modulo 90 deg
# and a yaw-symmetric object's modulo 180 deg, which the k = 4 and k = 2 pairs give as continuous
# features (the quaternion's (qw, qz) = (cos, sin)(yaw / 2) would need a 4-tooth saw for it).
ORACLE_QPOS = ("x", "y", "z", "qw", "qx", "qy", "qz")
ORACLE_YAW_HARMONICS = (1, 2, 4)
ORACLE_COORDINATES = ORACLE_QPOS + tuple(f"{f}{k}yaw" for k in ORACLE_YAW_HARMONICS for f in ("cos", "sin"))
# gym-aloha's start pose: per arm 6 joints + two finger positions.
START_ARM_POSE = (0, -0.96, 1.16, 0, -0.3, 0, 0.02239, -0.02239) * 2
# Finger position limits of the puppet gripper (gym_aloha.constants), for the 0..1 normalization.
GRIPPER_CLOSE, GRIPPER_OPEN = 0.01844, 0.05800
# The tool centre point (between the fingertips) lies this far (m) out along the gripper link's x axis.
TCP_OFFSET = 0.135
# The solid base under gym-aloha's 3 cm table slab (aloha_base_spec): its top this far (m) below the table
# surface (z = 0), the slab's footprint (x +-0.61 m, y 0.6 +-0.38 m), 30 cm deep.
TABLE_BASE_DEPTH = 0.005
TABLE_BASE_HALF_SIZE = (0.6096, 0.381, 0.15)


def pose_bodies(pose_layout) -> dict[str, int]:
    """``{body: offset of its x}`` in a pose vector laid out as ``pose_layout`` (an oracle env's
    ``state_layout`` after the joint state: ``oracle/<joint>/<coordinate>``, the body named without its
    ``/joint`` or ``_joint``), for the bodies whose ``x, y, z`` follow each other.

    >>> pose_bodies(["oracle/plate/joint/x", "oracle/plate/joint/y", "oracle/plate/joint/z",
    ...              "oracle/block/joint/x", "oracle/block/joint/y", "oracle/block/joint/z", "oracle/block/joint/qw"])
    {'plate': 0, 'block': 3}
    """
    names = list(pose_layout)
    out = {}
    for i, name in enumerate(names[:-2]):
        stem = name.rsplit("/", 1)[0]
        if name.endswith("/x") and names[i + 1] == stem + "/y" and names[i + 2] == stem + "/z":
            body = stem.removeprefix("oracle/").removesuffix("/joint").removesuffix("_joint")
            out[body] = i
    return out


def aloha_assets_dir() -> Path:
    """gym-aloha's asset folder (raises a clear error when gym-aloha is not installed)."""
    spec = importlib.util.find_spec("gym_aloha")
    if spec is None or spec.origin is None:
        raise ImportError("ALOHA needs gym-aloha's models: pip install 'geoalign-rl[aloha]' (gym-aloha==0.1.5)")
    return Path(spec.origin).parent / "assets"


def aloha_base_spec(control_mode: str, solid_table: bool = False):
    """An ``MjSpec`` of the two arms, table, lights and cameras, without task objects.

    ``solid_table``: a solid base under the table slab (see below); ``False`` is gym-aloha's model as it is.
    """
    mujoco = import_mujoco()
    assets = aloha_assets_dir()
    name = "bimanual_viperx_end_effector_transfer_cube.xml" if control_mode == "ee_mocap" else "bimanual_viperx_transfer_cube.xml"
    xml = (assets / name).read_text()
    xml = re.sub(r"<keyframe>.*?</keyframe>", "", xml, flags=re.S)  # its qpos includes the box
    xml = re.sub(r'<body name="box".*?</body>', "", xml, flags=re.S)  # the transfer-cube object
    xml = re.sub(r'<include file="([^"]+)"', lambda m: f'<include file="{assets / m.group(1)}"', xml)
    xml = xml.replace("<mujoco>", f'<mujoco model="aloha">\n<compiler meshdir="{assets}"/>', 1)
    spec = mujoco.MjSpec.from_string(xml)
    # gym-aloha takes inertia from geom groups 4-5 only; task objects in any group get theirs.
    spec.compiler.inertiagrouprange = [0, 5]
    # gym-aloha's table top is a 3 cm mesh slab with nothing below: an object pressed into it hard enough
    # (a gripper pushing down: about 200 N on a block) passes its mid-plane, the contact normal flips and
    # the object falls forever. A solid base under the slab, its top TABLE_BASE_DEPTH below the surface,
    # stops that. Only what sinks more than TABLE_BASE_DEPTH into the slab touches it, so an episode that
    # presses nothing that deep runs bit for bit as without it (one that does, does not: AlohaConfig);
    # group 3 keeps it out of every rendered camera.
    if not solid_table:
        return spec
    table = spec.body("table")
    table.add_geom(name="table_base", type=mujoco.mjtGeom.mjGEOM_BOX, size=TABLE_BASE_HALF_SIZE,
                   pos=[0.0, 0.0, -TABLE_BASE_DEPTH - TABLE_BASE_HALF_SIZE[2]], group=3, rgba=[0.5, 0.5, 0.5, 1.0])
    return spec


def normalize_gripper(position):
    """Finger position (m) -> 0 closed .. 1 open."""
    return (np.asarray(position) - GRIPPER_CLOSE) / (GRIPPER_OPEN - GRIPPER_CLOSE)


def unnormalize_gripper(value):
    """0 closed .. 1 open -> finger position (m)."""
    return np.asarray(value) * (GRIPPER_OPEN - GRIPPER_CLOSE) + GRIPPER_CLOSE


def tcp_position(physics, side: str) -> np.ndarray:
    """World position between ``side``'s fingertips: :data:`TCP_OFFSET` out along its gripper link's x axis."""
    link = physics.data.body(f"vx300s_{side}/gripper_link")
    return link.xpos + TCP_OFFSET * link.xmat.reshape(3, 3)[:, 0]


@dataclass
class AlohaConfig(MujocoConfig):
    """Settings of the ALOHA env (on top of :class:`~geoalign_rl.envs.mujoco.MujocoConfig`)."""

    cameras: tuple[str, ...] = tuple(ALOHA_CAMERAS)  # the paper's three views
    control_mode: str = "joint_pos"  # joint_pos (14-D absolute) or ee_mocap (16-D mocap targets)
    mocap_torque_scale: float = 10.0  # weld torque scale for ee_mocap on MuJoCo >= 3
    # Privileged observation (the learning ladder's first rung): append every task object's pose,
    # position (m), orientation quaternion (w, x, y, z) and yaw harmonics of each free joint
    # (ORACLE_COORDINATES), to the 14-D state.
    oracle: bool = False
    # With `oracle`: also each arm's TCP position (x, y, z; forward kinematics of its joints), after the poses.
    oracle_tcp: bool = False
    # Perturbed starts: the std (rad) of Gaussian noise added to each arm's six joint angles at reset
    # (grippers untouched), drawn from a child of the episode's seeded generator, so a seed places the
    # objects exactly as without it. Demonstrations from such starts leave the nominal path, which a
    # behaviour-cloned policy otherwise learns to copy (benchmarks/LADDER.md, rung 2). 0: the fixed start.
    start_pose_noise: float = 0.0
    # A solid base under gym-aloha's 3 cm table slab, so that an object pressed into the table cannot pass
    # through it and fall forever (aloha_base_spec). Episodes that press nothing more than 5 mm into the slab
    # are the same bit for bit with and without it; one that does is not (1 of the main job's 20 episodes:
    # benchmarks/LADDER.md). Off by default, so every number measured on gym-aloha's table stands.
    solid_table: bool = False

    PRESETS: ClassVar[dict] = {
        # Paper, training configuration table: 3 views at 224 x 224, 20 Hz control.
        "paper": {"image_size": (224, 224), "control_hz": 20.0},
        "cpu": {},
        # gym-aloha's own rate (50 Hz), e.g. to compare with its scripted policies.
        "gym_aloha": {"control_hz": 50.0},
    }

    def __post_init__(self):
        super().__post_init__()
        check(self.control_mode in CONTROL_MODES, "control_mode", self.control_mode, f"one of {CONTROL_MODES}")
        check(isinstance(self.start_pose_noise, (int, float)) and not isinstance(self.start_pose_noise, bool)
              and math.isfinite(self.start_pose_noise) and 0 <= self.start_pose_noise <= 0.5,
              "start_pose_noise", self.start_pose_noise, "a std in [0, 0.5] radians")
        check(not self.oracle_tcp or self.oracle, "oracle_tcp", self.oracle_tcp,
              "False without oracle=True (the TCP entries follow the objects' poses in the oracle state)")


class AlohaEnv(MujocoEnv):
    """The bimanual ALOHA running ``task`` (see the module docstring for state, actions, cameras).

    Args:
        task: an :class:`~geoalign_rl.tasks.aloha.base.AlohaTask` instance.
        config: an :class:`AlohaConfig` (``max_episode_steps=None`` uses the task's budget).
    """

    state_layout: tuple[str, ...] = ALOHA_STATE_LAYOUT  # + the oracle entries with oracle=True
    # with oracle=True: {layout prefix of a body's entries: n} for the task's yaw_symmetry bodies (their
    # yaw is seen modulo 2 pi / n: geoalign_rl.policy.symmetric_yaw.SymmetricYaw)
    oracle_yaw_symmetry: dict[str, int] = {}
    camera_aliases = ALOHA_CAMERAS
    default_cameras = tuple(ALOHA_CAMERAS)

    def __init__(self, task, config: AlohaConfig | None = None, *, device=None):
        self.task = task
        config = config if config is not None else AlohaConfig()
        self.control_mode = config.control_mode
        self.default_max_episode_steps = task.max_episode_steps
        super().__init__(config, instruction=task.instruction, device=device)

    # -- model --------------------------------------------------------------------------------
    def _build_model(self):
        mujoco = import_mujoco()
        spec = aloha_base_spec(self.control_mode, self.config.solid_table)
        self.task.build_scene(spec)
        model = spec.compile()
        if self.control_mode == "ee_mocap":
            welds = model.eq_type == mujoco.mjtEq.mjEQ_WELD
            model.eq_data[welds, 10] = self.config.mocap_torque_scale
            # weld of gripper_link (body2) to its mocap (body1): relative pose of body2 in body1
            self._weld_rel = {}
            for w in np.flatnonzero(welds):
                side = "left" if "left" in model.body(int(model.eq_obj2id[w])).name else "right"
                self._weld_rel[side] = (model.eq_data[w, 3:6].copy(), model.eq_data[w, 6:10].copy())
        self._index(model)
        self._oracle_qpos = np.zeros(0, dtype=int)
        if self.config.oracle:
            free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
            if not free:
                raise ValueError(f"oracle=True: task {type(self.task).__name__} has no free object to observe")
            self._oracle_qpos = np.concatenate([int(model.jnt_qposadr[j]) + np.arange(7) for j in free])
            # an axisymmetric object's orientation is no information, only a random number per episode
            round_ = {f"{b}/joint" for b in getattr(self.task, "axisymmetric", ())}
            unknown = round_ - {model.joint(j).name for j in free}
            if unknown:
                raise ValueError(f"{type(self.task).__name__}.axisymmetric names {sorted(unknown)}: expected "
                                 f"bodies with a free joint ({[model.joint(j).name for j in free]})")
            entries = [(model.joint(j).name, c) for j in free for c in ORACLE_COORDINATES]
            self._oracle_keep = np.array([j not in round_ or c in ("x", "y", "z") for j, c in entries])
            self.state_layout = ALOHA_STATE_LAYOUT + tuple(
                f"oracle/{j}/{c}" for (j, c), keep in zip(entries, self._oracle_keep) if keep
            )
            if self.config.oracle_tcp:
                self.state_layout += tuple(f"oracle/tcp_{side}/{c}" for side in ("left", "right") for c in "xyz")
            symmetric = {f"{b}/joint": int(n) for b, n in getattr(self.task, "yaw_symmetry", {}).items()}
            unknown = set(symmetric) - {model.joint(j).name for j in free} | (set(symmetric) & round_)
            if unknown:
                raise ValueError(f"{type(self.task).__name__}.yaw_symmetry names {sorted(unknown)}: expected bodies "
                                 "with a free joint that are not axisymmetric")
            self.oracle_yaw_symmetry = {f"oracle/{j}": n for j, n in symmetric.items()}
        return model

    def _index(self, model) -> None:
        """qpos addresses and actuator ids of the arm joints and fingers, by name."""
        self._qpos_arm, self._qpos_finger, self._ctrl_arm, self._ctrl_finger = {}, {}, {}, {}
        actuator_of_joint = {int(model.actuator_trnid[i, 0]): i for i in range(model.nu)}
        for side in ("left", "right"):
            arm = [model.joint(f"vx300s_{side}/{j}") for j in _ARM_JOINTS]
            fingers = [model.joint(f"vx300s_{side}/{f}") for f in ("left_finger", "right_finger")]
            self._qpos_arm[side] = np.array([int(j.qposadr[0]) for j in arm])
            self._qpos_finger[side] = np.array([int(j.qposadr[0]) for j in fingers])
            self._ctrl_arm[side] = np.array([actuator_of_joint.get(j.id, -1) for j in arm])
            self._ctrl_finger[side] = np.array([actuator_of_joint[j.id] for j in fingers])

    @property
    def action_layout(self) -> tuple[str, ...]:
        """``joint_pos``: the 14 joint names of the state (absolute targets); ``ee_mocap``: per arm
        ``<side>_mocap/<x, y, z, qw, qx, qy, qz>`` then ``<side>_gripper``."""
        if self.control_mode == "ee_mocap":
            return tuple(name for side in ("left", "right")
                         for name in (*(f"{side}_mocap/{c}" for c in ORACLE_QPOS), f"{side}_gripper"))
        return ALOHA_STATE_LAYOUT

    # -- hooks --------------------------------------------------------------------------------
    def _action_bounds(self):
        if self.control_mode == "ee_mocap":
            per_arm_low = [-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 0.0]
            per_arm_high = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
            return np.array(per_arm_low * 2), np.array(per_arm_high * 2)
        model = self.physics.model
        low, high = [], []
        for side in ("left", "right"):
            low += list(model.actuator_ctrlrange[self._ctrl_arm[side], 0]) + [0.0]
            high += list(model.actuator_ctrlrange[self._ctrl_arm[side], 1]) + [1.0]
        return np.array(low), np.array(high)

    def _apply_action(self, action: np.ndarray) -> None:
        data = self.physics.data
        if action.shape != (self.action_dim,):
            raise ValueError(f"action shape {action.shape} is invalid: expected ({self.action_dim},)")
        if self.control_mode == "ee_mocap":
            for i, side in enumerate(("left", "right")):
                a = action[8 * i : 8 * i + 8]
                data.mocap_pos[i] = a[:3]
                data.mocap_quat[i] = a[3:7] / max(np.linalg.norm(a[3:7]), 1e-8)
                finger = float(unnormalize_gripper(a[7]))
                data.ctrl[self._ctrl_finger[side]] = (finger, -finger)
            return
        for i, side in enumerate(("left", "right")):
            a = action[7 * i : 7 * i + 7]
            data.ctrl[self._ctrl_arm[side]] = a[:6]
            finger = float(unnormalize_gripper(a[6]))
            data.ctrl[self._ctrl_finger[side]] = (finger, -finger)

    def _state(self) -> np.ndarray:
        qpos = self.physics.data.qpos
        parts = []
        for side in ("left", "right"):
            parts.append(qpos[self._qpos_arm[side]])
            parts.append(normalize_gripper(qpos[self._qpos_finger[side][:1]]))
        if len(self._oracle_qpos):
            poses = qpos[self._oracle_qpos].reshape(-1, 7)  # [objects, x y z qw qx qy qz]
            w, x, y, z = poses[:, 3:].T
            yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # [objects]
            k = np.asarray(ORACLE_YAW_HARMONICS, dtype=float)
            angles = yaw[:, None] * k  # [objects, harmonics]
            harmonics = np.stack([np.cos(angles), np.sin(angles)], axis=-1).reshape(len(poses), -1)
            parts.append(np.concatenate([poses, harmonics], axis=1).reshape(-1)[self._oracle_keep])
            if self.config.oracle_tcp:  # the kinematics the task's evaluation reads too (MuJoCo's last substep)
                parts += [tcp_position(self.physics, side) for side in ("left", "right")]
        return np.concatenate(parts)

    def _initialize_episode(self, rng: np.random.Generator) -> None:
        physics = self.physics
        data = physics.data
        noise = self.config.start_pose_noise
        arm_rng = rng.spawn(1)[0] if noise else None  # a child: the task's draws from rng stay as they were
        for i, side in enumerate(("left", "right")):
            pose = np.array(START_ARM_POSE[8 * i : 8 * i + 8], dtype=float)
            if arm_rng is not None:
                pose[:6] += noise * arm_rng.standard_normal(6)
            data.qpos[self._qpos_arm[side]] = pose[:6]
            data.qpos[self._qpos_finger[side]] = pose[6:]
            if self.control_mode == "joint_pos":
                data.ctrl[self._ctrl_arm[side]] = pose[:6]
                data.ctrl[self._ctrl_finger[side]] = pose[6:]
            else:  # grippers start closed, as in gym-aloha's end-effector tasks
                data.ctrl[self._ctrl_finger[side]] = (GRIPPER_CLOSE, -GRIPPER_CLOSE)
        physics.forward()
        if self.control_mode == "ee_mocap":  # mocap bodies start where the welds already hold
            for i, side in enumerate(("left", "right")):
                data.mocap_pos[i], data.mocap_quat[i] = self.tcp_pose(side)
        self.task.initialize_episode(physics, rng)
        physics.forward()

    def _evaluate(self) -> dict[str, Any]:
        return self.task.evaluate(self.physics)

    def _reward(self, info: dict[str, Any]) -> float:
        return self.task.compute_normalized_dense_reward(self.physics, info)

    def tcp_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """``side``'s mocap-frame pose that the weld holds now: what an ``ee_mocap`` action commands.

        On MuJoCo >= 3 gym-aloha's welds keep the relative pose of the model's reference
        configuration, which puts the mocap frame 13.5 cm ahead of ``gripper_link``, between the
        fingers: a tool centre point. Only in ``ee_mocap`` mode.
        """
        if self.control_mode != "ee_mocap":
            raise ValueError(f"tcp_pose needs control_mode='ee_mocap', not {self.control_mode!r}")
        mujoco = self.physics.mujoco
        pos, quat = self.gripper_pose(side)
        relpos, relquat = self._weld_rel[side]
        conj, mocap_quat, offset = np.zeros(4), np.zeros(4), np.zeros(3)
        mujoco.mju_negQuat(conj, relquat)
        mujoco.mju_mulQuat(mocap_quat, quat, conj)  # gripper = mocap * rel
        mujoco.mju_rotVecQuat(offset, relpos, mocap_quat)
        return pos - offset, mocap_quat

    def gripper_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion (w, x, y, z) of ``side``'s gripper link (``left``/``right``)."""
        if side not in ("left", "right"):
            raise ValueError(f"side={side!r} is invalid: expected 'left' or 'right'")
        name = f"vx300s_{side}/gripper_link"
        return self.physics.body_pos(name), self.physics.body_quat(name)
