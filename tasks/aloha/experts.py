"""Scripted end-effector experts for the ALOHA geometry suite, replayed as joint-position demonstrations.

As in the original ALOHA work (ACT's ``scripted_policy.py``), each expert is a list of timed
end-effector waypoints per arm, computed from the privileged object poses of the episode. They are
executed in the **end-effector sim** (``control_mode="ee_mocap"``: mocap bodies welded to the
grippers), the arm joint positions reached there are recorded, and the recording is replayed in
the joint-space env the policy is trained on (``joint_pos``, 14-D absolute joint positions), where
the task's own success decides whether the demonstration counts.

**Mocap = fingertip point.** gym-aloha's welds keep a relative pose (computed by MuJoCo from the
model's reference configuration): the mocap body sits 13.5 cm out along the gripper link's x axis,
between the fingertips (the *TCP*), and the right weld turns the gripper by 180 deg about z. The
experts command the TCP and the gripper-link orientation; :class:`EndEffectorSim` converts them to
mocap targets through the welds' relative poses read from ``model.eq_data`` (as
:meth:`~geoalign_rl.envs.aloha.AlohaEnv.tcp_pose` does), so nothing here depends on that offset
being 13.5 cm. It sets the mocap bodies itself, between physics substeps, rather than through
``env.step``: the targets move five times per control step, and no camera is rendered.

**Replay.** Action ``t`` of the demonstration is the arm joint positions the end-effector sim
reached at the end of step ``t`` plus the gripper command, so the joint env's position actuators
track the scripted motion with one control step of lead.

Usage (one command per task; the success rate over 50 seeds is in ``tasks/aloha/EXPERTS.md``)::

    python benchmarks/aloha_experts.py --task aloha/transparent_bottle --episodes 50

Example:
    >>> expert = get_expert("aloha/plate_left")
    >>> actions, ee_info = expert.joint_trajectory(seed=0)
    >>> actions.shape[1], bool(ee_info["success"])
    (14, True)
    >>> expert.close()
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from geoalign_rl import keys

__all__ = [
    "Waypoint",
    "ArmScript",
    "EndEffectorSim",
    "ScriptedExpert",
    "register_expert",
    "get_expert",
    "EXPERTS",
    "top_down_quat",
    "face_yaw",
    "heading",
    "gripper_opening",
    "pick",
    "place",
    "ring_pinch",
    "ARM_BASES",
]

SIDES = ("left", "right")
OPEN, CLOSED = 1.0, 0.0  # normalized gripper commands


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _quat_mul(_quat_mul(q, np.array([0.0, *v])), _quat_conj(q))[1:]


def _nlerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    if np.dot(a, b) < 0:
        b = -b
    q = (1 - s) * a + s * b
    return q / np.linalg.norm(q)


def top_down_quat(yaw: float, pitch: float = np.pi / 2) -> np.ndarray:
    """Gripper-link orientation pointing down: x axis tilted ``pitch`` below horizontal, yawed by ``yaw``.

    ``yaw`` is the heading of the gripper's x axis in the table plane (0: +x, the left arm's
    forward direction); the fingers close along the gripper's y axis, perpendicular to it.

    >>> np.round(_quat_rotate(top_down_quat(0.0), np.array([1.0, 0, 0])), 6).tolist()
    [0.0, 0.0, -1.0]
    """
    q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q_pitch = np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])
    return _quat_mul(q_yaw, q_pitch)


@dataclass(frozen=True)
class Waypoint:
    """Where one arm's TCP is at time ``t`` (s): position, gripper-link orientation, gripper command."""

    t: float
    xyz: np.ndarray
    quat: np.ndarray
    gripper: float


class ArmScript:
    """A piecewise-linear end-effector trajectory of one arm, built move by move.

    >>> s = ArmScript(np.zeros(3), top_down_quat(0.0))
    >>> s.move(1.0, [0.1, 0, 0]).hold(0.5, gripper=0.0).duration
    1.5
    >>> np.round(s.at(0.5)[0], 3).tolist(), s.at(2.0)[2]
    ([0.05, 0.0, 0.0], 0.0)
    """

    def __init__(self, xyz, quat, gripper: float = CLOSED):
        self.waypoints = [Waypoint(0.0, np.asarray(xyz, float), np.asarray(quat, float), float(gripper))]

    @property
    def duration(self) -> float:
        """Time of the last waypoint (s)."""
        return self.waypoints[-1].t

    @property
    def last(self) -> Waypoint:
        return self.waypoints[-1]

    def move(self, dt: float, xyz=None, quat=None, gripper: float | None = None) -> "ArmScript":
        """Goes linearly to ``xyz`` / ``quat`` / ``gripper`` (unchanged where ``None``) in ``dt`` seconds."""
        if dt <= 0:
            raise ValueError(f"dt={dt} is invalid: expected > 0 s")
        last = self.last
        self.waypoints.append(
            Waypoint(
                last.t + dt,
                last.xyz if xyz is None else np.asarray(xyz, float),
                last.quat if quat is None else np.asarray(quat, float),
                last.gripper if gripper is None else float(gripper),
            )
        )
        return self

    def hold(self, dt: float, gripper: float | None = None) -> "ArmScript":
        """Stays in place for ``dt`` seconds (moving the gripper to ``gripper`` if given)."""
        return self.move(dt, gripper=gripper)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """``(xyz, quat, gripper)`` at time ``t`` (the last waypoint after the end)."""
        wps = self.waypoints
        if t >= wps[-1].t:
            return wps[-1].xyz, wps[-1].quat, wps[-1].gripper
        i = max(k for k, w in enumerate(wps) if w.t <= t)
        a, b = wps[i], wps[i + 1]
        s = (t - a.t) / (b.t - a.t)
        return (1 - s) * a.xyz + s * b.xyz, _nlerp(a.quat, b.quat, s), (1 - s) * a.gripper + s * b.gripper


class EndEffectorSim:
    """The mocap end-effector sim of an ALOHA task, driving both TCPs along :class:`ArmScript`\\ s.

    Args:
        task_id: an ``aloha/<name>`` task id.
    """

    TARGET_UPDATES = 5  # mocap target updates per control step (every 10 ms at 20 Hz)

    def __init__(self, task_id: str, **env_options):
        import mujoco

        from geoalign_rl.tasks import make_env

        # env_options: the joint env's scene settings that the plan must share (e.g. start_pose_noise)
        self.env = make_env(task_id, control_mode="ee_mocap", cameras=("cam_high",), image_size=8, camera_params=False,
                            **env_options)
        model = self.env.physics.model
        welds = np.flatnonzero(model.eq_type == mujoco.mjtEq.mjEQ_WELD)
        self._mocap_of_side, self._rel = {}, {}
        for w in welds:
            b1, b2 = int(model.eq_obj1id[w]), int(model.eq_obj2id[w])
            side = next(s for s in SIDES if model.body(b2).name == f"vx300s_{s}/gripper_link")
            # weld: gripper pose = mocap pose * (relpos, relquat)
            self._mocap_of_side[side] = int(model.body_mocapid[b1])
            self._rel[side] = (model.eq_data[w, 3:6].copy(), model.eq_data[w, 6:10].copy())
        # qpos addresses of the arm joints and actuators of the fingers, by name
        arm_joints = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
        actuator_of_joint = {int(model.actuator_trnid[i, 0]): i for i in range(model.nu)}
        self._qpos_arm = {
            side: [int(model.joint(f"vx300s_{side}/{j}").qposadr[0]) for j in arm_joints] for side in SIDES
        }
        self._ctrl_fingers = {
            side: [actuator_of_joint[model.joint(f"vx300s_{side}/{f}").id] for f in ("left_finger", "right_finger")]
            for side in SIDES
        }
        self.n_substeps = self.env.n_substeps
        self.dt = self.n_substeps * model.opt.timestep

    @property
    def physics(self):
        return self.env.physics

    def reset(self, seed: int):
        """Resets the episode of ``seed`` (the same scene as the joint env's), the mocaps held on the TCPs."""
        self.env.reset(self.env.full_done_spec.zero().update({keys.SEED: torch.tensor([seed])}))
        for side in SIDES:
            xyz, quat = self.tcp_pose(side)
            self._set_target(side, xyz, quat)
        return self.physics

    def tcp_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Current TCP position and gripper-link orientation of ``side``."""
        link = self.physics.data.body(f"vx300s_{side}/gripper_link")
        relpos, relquat = self._rel[side]
        mocap_quat = _quat_mul(link.xquat, _quat_conj(relquat))
        return link.xpos - _quat_rotate(mocap_quat, relpos), link.xquat.copy()

    def _set_target(self, side: str, xyz, gripper_quat) -> None:
        relpos, relquat = self._rel[side]
        i = self._mocap_of_side[side]
        self.physics.data.mocap_pos[i] = xyz
        self.physics.data.mocap_quat[i] = _quat_mul(gripper_quat, _quat_conj(relquat))

    def run(self, scripts: dict[str, ArmScript], extra_time: float = 0.5) -> tuple[np.ndarray, dict[str, Any]]:
        """Executes ``scripts`` (one per side; a missing side holds still); returns the joint actions.

        Returns:
            ``actions`` ``[T, 14]`` (arm joint positions reached after each step + gripper command,
            in the joint env's layout) and the task's evaluation at the end of the run.
        """
        from geoalign_rl.envs.aloha import unnormalize_gripper

        data = self.physics.data
        scripts = dict(scripts)
        for side in SIDES:
            if side not in scripts:
                scripts[side] = ArmScript(*self.tcp_pose(side), gripper=CLOSED)
        duration = max(s.duration for s in scripts.values()) + extra_time
        steps = int(np.ceil(duration / self.dt))
        chunks = np.diff(np.linspace(0, self.n_substeps, self.TARGET_UPDATES + 1).round().astype(int))
        timestep = self.physics.model.opt.timestep
        actions = np.zeros((steps, 14))
        for t in range(steps):
            grippers, done = {}, 0
            for chunk in chunks:  # targets move TARGET_UPDATES times per control step
                done += int(chunk)
                time = t * self.dt + done * timestep
                for side, script in scripts.items():
                    xyz, quat, grippers[side] = script.at(time)
                    self._set_target(side, xyz, quat)
                    finger = float(unnormalize_gripper(grippers[side]))
                    data.ctrl[self._ctrl_fingers[side]] = (finger, -finger)
                self.physics.step(int(chunk))
            for i, side in enumerate(SIDES):
                actions[t, 7 * i : 7 * i + 6] = data.qpos[self._qpos_arm[side]]
                actions[t, 7 * i + 6] = grippers[side]
        self.physics.forward()
        return actions, self.env.task.evaluate(self.physics)

    def close(self) -> None:
        self.env.close()


class ScriptedExpert:
    """A task's scripted expert: plans arm scripts from the episode's scene, records joint actions.

    Subclasses implement :meth:`plan`. Calling the expert as a TorchRL policy (``env.rollout(n,
    policy=expert)`` on the task's joint-space env) replays the demonstration of the episode's
    seed (read from ``td["seed"]``; plan caching per seed), holding the last action after its end.
    """

    task_id: str = ""

    def __init__(self):
        self._sim: EndEffectorSim | None = None
        # Scene settings of the env the plan is replayed in that the end-effector sim must share (e.g.
        # {"start_pose_noise": 0.1}); set before the first plan.
        self.env_options: dict[str, Any] = {}
        self._cache: dict[int, np.ndarray] = {}
        self._cursor: tuple[int, int] | None = None  # (seed, next step)

    @property
    def sim(self) -> EndEffectorSim:
        if self._sim is None:
            self._sim = EndEffectorSim(self.task_id, **self.env_options)
        return self._sim

    def plan(self, sim: EndEffectorSim) -> dict[str, ArmScript]:
        """Arm scripts for the scene now in ``sim.physics`` (privileged state)."""
        raise NotImplementedError

    def joint_trajectory(self, seed: int) -> tuple[np.ndarray, dict[str, Any]]:
        """The joint-space actions ``[T, 14]`` of the episode of ``seed`` and the end-effector run's evaluation."""
        if seed is None or seed < 0:
            raise ValueError(f"seed={seed!r} is invalid: the expert replays a seeded episode, expected >= 0")
        sim = self.sim
        sim.reset(seed)
        actions, info = sim.run(self.plan(sim))
        self._cache = {seed: actions}
        return actions, info

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        seed = int(td.get(keys.SEED).reshape(-1)[0])
        step = td.get(keys.STEP, None)
        if self._cursor is None or self._cursor[0] != seed or (step is not None and int(step.reshape(-1)[0]) == 0):
            if seed not in self._cache:
                self.joint_trajectory(seed)
            self._cursor = (seed, 0)
        seed, t = self._cursor
        self._cursor = (seed, t + 1)
        actions = self._cache[seed]
        return td.set(keys.ACTION, torch.as_tensor(actions[min(t, len(actions) - 1)], dtype=torch.float32))

    def reset(self) -> None:
        """Forgets where the replay is (the next call starts the episode of its seed from step 0)."""
        self._cursor = None

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None


EXPERTS: dict[str, Callable[[], ScriptedExpert]] = {}


def register_expert(task_id: str):
    """Class decorator: ``cls`` is the scripted expert of ``task_id``."""

    def wrap(cls):
        cls.task_id = task_id
        EXPERTS[task_id] = cls
        return cls

    return wrap


def get_expert(task_id: str) -> ScriptedExpert:
    """A new scripted expert for ``task_id`` (a ``KeyError`` listing the tasks that have one)."""
    import geoalign_rl.tasks.aloha  # noqa: F401  (registers the tasks and their experts)

    if task_id not in EXPERTS:
        raise KeyError(f"no scripted expert for {task_id!r}; experts exist for {sorted(EXPERTS)}")
    return EXPERTS[task_id]()


# -- shared motions ---------------------------------------------------------------------------------
def face_yaw(heading: float, object_yaw: float) -> float:
    """The gripper yaw closest to ``heading`` that pinches a box of yaw ``object_yaw`` across two faces.

    >>> round(face_yaw(0.0, 1.4), 4)  # a box turned by 1.4 rad is pinched at 1.4 - pi / 2
    -0.1708
    """
    k = np.round((heading - object_yaw) / (np.pi / 2))
    return float(object_yaw + k * np.pi / 2)


def pick(script: ArmScript, xyz: Sequence[float], yaw: float, *, above: float = 0.08, t_move: float = 1.5,
         pitch: float = np.pi / 2) -> ArmScript:
    """Appends: open above ``xyz``, go down, close, lift back up."""
    xyz = np.asarray(xyz, float)
    quat = top_down_quat(yaw, pitch)
    up = xyz + [0, 0, above]
    script.move(t_move, up, quat, gripper=OPEN)
    script.move(0.8, xyz)
    script.hold(0.6, gripper=CLOSED)
    script.hold(0.2)
    script.move(0.8, up)
    return script


def place(script: ArmScript, xyz: Sequence[float], *, above: float = 0.08, t_move: float = 1.5,
          retreat: float = 0.1) -> ArmScript:
    """Appends: carry above ``xyz``, go down to it, open, rise by ``retreat``."""
    xyz = np.asarray(xyz, float)
    script.move(t_move, xyz + [0, 0, above])
    script.move(0.8, xyz)
    script.hold(0.5, gripper=OPEN)
    script.move(0.8, xyz + [0, 0, retreat])
    return script


ARM_BASES = {"left": np.array([-0.469, 0.5]), "right": np.array([0.469, 0.5])}  # gym-aloha's arm bases (x, y)
FINGER_CLOSED_AT = 0.02239  # finger joint position at which the two fingertips touch (m)


def heading(side: str, xy: Sequence[float]) -> float:
    """Direction (rad) from ``side``'s arm base to ``xy`` in the table plane."""
    d = np.asarray(xy[:2]) - ARM_BASES[side]
    return float(np.arctan2(d[1], d[0]))


def gripper_opening(width: float) -> float:
    """Normalized gripper command that leaves ``width`` (m) between the fingertips."""
    from geoalign_rl.envs.aloha import normalize_gripper

    return float(np.clip(normalize_gripper(FINGER_CLOSED_AT + width / 2), 0.0, 1.0))


def ring_pinch(script: ArmScript, side: str, centre: Sequence[float], dims, grasp_z: float,
               *, above: float = 0.08) -> np.ndarray:
    """Appends a top-down pinch of a ring's wall and a lift; returns the TCP's (x, y) offset from the centre.

    The wall is pinched where its radial direction is perpendicular to the arm's heading, so the
    gripper keeps its natural wrist rotation; the fingers open just enough for the wall (one
    finger goes down into the hole).
    """
    h = heading(side, centre)
    radial = np.array([-np.sin(h), np.cos(h)])
    offset = dims.mid_radius * radial
    xy = np.asarray(centre[:2]) + offset
    quat = top_down_quat(h)
    opening = gripper_opening(dims.wall + 0.014)
    script.move(1.5, [*xy, grasp_z + above], quat, gripper=opening)
    script.move(0.8, [*xy, grasp_z])
    script.hold(0.6, gripper=CLOSED)
    script.hold(0.2)
    script.move(0.8, [*xy, grasp_z + above])
    return offset
