"""ManiSkill3 as a TorchRL environment serving multi-view RGB, proprioception and success.

ManiSkill returns torch tensors with a leading batch dimension of 1 and an unbatched action space,
so TorchRL's ``GymWrapper`` rejects it as is. :class:`ManiSkillWrapper` is the adapter: it squeezes
the leading dimension, turns images to ``[3, H, W]``, depth from int16 millimetres to float32
metres, reads ``success`` from ``info``, and declares the schema of :mod:`geoalign_rl.envs.schema`.
:class:`ManiSkillEnv` builds the simulator (``gym.make``) and wraps it.

**Backends.** ``backend="auto"`` picks ``physx_cuda``/``sapien_cuda`` when CUDA and an NVIDIA Vulkan
driver are present and ``cpu``/``sapien_cpu`` (lavapipe) otherwise. The CPU sim holds one env per
process: batch several with :func:`geoalign_rl.tasks.make_batched_env` (``ParallelEnv``).

**Resets.** ``reconfiguration_freq=1`` (the default of :class:`ManiSkillConfig`) rebuilds the scene at
every reset, so an episode is a function of its seed alone, whatever the env ran before (and one env
and ``--num-envs 4`` give the same records): with ManiSkill's default (0) the CPU sim keeps state
across resets and a seed's episode parts from its fresh run once the robot touches an object. It costs
~0.3 s per reset on CPU.

**Cameras.** The task's ``base_camera``; ``hand_camera`` on the wrist comes with the
``panda_wristcam`` robot, which is picked automatically when ``hand_camera`` is requested; any other
camera is added by pose through ``extra_cameras={"name": CameraPose(eye, target, fov)}``. Every
camera costs a fixed ~70-80 ms per step under lavapipe whatever its resolution.

**State layout (Panda).** 16 values: the 9 joint positions ``panda_joint1..7``,
``panda_finger_joint1..2`` (rad, m), then the TCP pose in the robot base frame's world coordinates
``tcp_x, tcp_y, tcp_z`` (m) and ``tcp_qw, tcp_qx, tcp_qy, tcp_qz``. A robot without a TCP link
serves its joint positions only. ``env.state_layout`` names every entry. With ``oracle=True``
(:data:`ORACLE_OBJECTS` tasks) the task objects' true poses follow, ManiSkill's privileged state:
``oracle/<object>/<coordinate>`` in world metres (PushCube-v1: the cube's ``x, y, z``, then the
target's ``x, y``), the labels of a learned pose readout and the input of a state-only policy.

**Control modes.** ``pd_ee_delta_pose`` (default, 7-D: xyz delta, axis-angle delta, gripper),
``pd_ee_delta_pos`` (4-D), ``pd_joint_delta_pos`` (8-D), and ``pd_joint_pos`` (8-D, what ManiSkill's
motion-planning experts record; ``mani_skill.trajectory.replay_trajectory -c MODE`` converts
recorded demos to the others). ``env.action_layout`` names each action dim: ``pd_joint_pos``'s arm
dims after their joints (absolute targets, as in ``state_layout``), every other ``<controller>/<i>``.
The simulator state is read and written with
:meth:`ManiSkillWrapper.get_sim_state` / :meth:`ManiSkillWrapper.set_sim_state` for demo replay.

Example (needs SAPIEN rendering; ``gym.make`` takes 5-15 s on CPU, so not run as a doctest)::

    env = ManiSkillEnv("PickCube-v1", cameras=("base_camera", "hand_camera"), image_size=64)
    td = env.rollout(3)
    td["observation", "image", "hand_camera"].shape  # torch.Size([3, 3, 64, 64])
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.common import _EnvWrapper

from geoalign_rl import keys
from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.envs.schema import action_spec, as_image_size, done_spec, observation_spec, reward_spec
from geoalign_rl.envs.schema import hwc_to_chw, observation_tensordict, reset_output, reset_seed, step_output

__all__ = ["ManiSkillWrapper", "ManiSkillEnv", "ManiSkillConfig", "CameraPose", "CONTROL_MODES", "ORACLE_OBJECTS",
           "oracle_layout"]

# Control modes this project uses (the demos are converted to one of these).
CONTROL_MODES = ("pd_ee_delta_pose", "pd_ee_delta_pos", "pd_joint_delta_pos", "pd_joint_pos")
_TCP_LAYOUT = ("tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz")
_POSE_COORDINATES = ("x", "y", "z", "qw", "qx", "qy", "qz")  # an actor's raw_pose, in this order

# ManiSkill env id -> the objects its oracle observation serves: (name, the task's actor attribute, the
# coordinates of the actor's world pose served). Each is what the task randomizes and its success reads
# (mani_skill/envs/tasks/tabletop): PushCube/PullCube place an unrotated cube and the target disc
# (whose height is fixed, so x, y); PickCube and StackCube also turn the cubes about z (so the quaternion).
ORACLE_OBJECTS: Mapping[str, tuple[tuple[str, str, tuple[str, ...]], ...]] = MappingProxyType({
    "PushCube-v1": (("cube", "obj", ("x", "y", "z")), ("goal", "goal_region", ("x", "y"))),
    "PullCube-v1": (("cube", "obj", ("x", "y", "z")), ("goal", "goal_region", ("x", "y"))),
    "PickCube-v1": (("cube", "cube", _POSE_COORDINATES), ("goal", "goal_site", ("x", "y", "z"))),
    "StackCube-v1": (("cube_a", "cubeA", _POSE_COORDINATES), ("cube_b", "cubeB", _POSE_COORDINATES)),
})


def oracle_layout(env_id: str) -> tuple[str, ...]:
    """The names of the oracle entries ``ManiSkillEnv(env_id, oracle=True)`` appends to its state.

    Example:
        >>> oracle_layout("PushCube-v1")
        ('oracle/cube/x', 'oracle/cube/y', 'oracle/cube/z', 'oracle/goal/x', 'oracle/goal/y')
    """
    if env_id not in ORACLE_OBJECTS:
        raise ConfigError(f"oracle=True is invalid for {env_id!r}: the oracle observation exists for "
                          f"{sorted(ORACLE_OBJECTS)}")
    return tuple(f"oracle/{name}/{c}" for name, _, coords in ORACLE_OBJECTS[env_id] for c in coords)


@dataclass(frozen=True)
class CameraPose:
    """A static camera added by pose: looks from ``eye`` at ``target`` (world metres), ``fov`` rad."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float = 1.0


@dataclass
class ManiSkillConfig(PresetConfig):
    """Settings of a ManiSkill env (everything :class:`ManiSkillEnv` takes besides the env id)."""

    # What the policy sees.
    cameras: tuple[str, ...] = ("base_camera", "hand_camera")  # served in this order; (): no image (nothing rendered)
    image_size: tuple[int, int] = (128, 128)  # (H, W) of every camera
    depth: bool = False  # also serve metric depth per camera (float32 metres)
    camera_params: bool = True  # also serve intrinsics / extrinsics per camera
    oracle: bool = False  # append the task objects' true poses to the state (ORACLE_OBJECTS; privileged)
    # What the policy does.
    control_mode: str = "pd_ee_delta_pose"  # one of CONTROL_MODES
    # ManiSkill reward mode (normalized_dense, dense, sparse); None: normalized_dense where the task
    # has it, else sparse (PlugCharger-v1 has no dense reward).
    reward_mode: str | None = None
    max_episode_steps: int | None = None  # None: the task registry's (or ManiSkill's) budget
    # Where it runs.
    backend: str = "auto"  # auto, cpu or cuda: ManiSkill's simulation and render backends
    # ManiSkill's reconfiguration_freq: rebuild the scene every this many resets (0: only when built;
    # None: the task's own default, 0 for most, every reset for e.g. PegInsertionSide-v1). 1 makes an episode a function of its seed alone: the CPU sim keeps state a
    # reset does not clear, so without it a seed's episode depends on the episodes run before it in
    # the same env (a scripted PushCube push parts at its first contact; with the shipped policy seed
    # 1002 run third parts from seed 1002 run first by 1e-7 at step 62, and 5 of 20 records differ
    # from one env to four: benchmarks/THROUGHPUT.md). Costs ~0.3 s per reset on CPU (not measured on
    # a GPU backend, where a rebuild costs more).
    reconfiguration_freq: int | None = 1
    robot_uids: str | None = None  # None: panda_wristcam if hand_camera is requested, else default

    PRESETS: ClassVar[dict] = {
        # Paper, training configuration table: images resized to 224 x 224.
        "paper": {"image_size": (224, 224)},
        # CPU default: 128 x 128 (a camera's cost under lavapipe barely depends on resolution).
        "cpu": {},
    }

    def __post_init__(self):
        self.image_size = as_image_size(self.image_size)
        self.cameras = tuple(self.cameras)
        check(not self.depth or len(self.cameras) > 0, "depth", self.depth, "False without a camera")
        check(len(set(self.cameras)) == len(self.cameras), "cameras", self.cameras, "distinct names")
        check(self.control_mode in CONTROL_MODES, "control_mode", self.control_mode, f"one of {CONTROL_MODES}")
        check(self.backend in ("auto", "cpu", "cuda"), "backend", self.backend, "'auto', 'cpu' or 'cuda'")
        freq = self.reconfiguration_freq
        check(freq is None or (isinstance(freq, int) and not isinstance(freq, bool) and freq >= 0), "reconfiguration_freq",
              freq, "None or an integer >= 0 (1: every reset, 0: only when built, None: the task's default)")
        check(
            self.max_episode_steps is None or self.max_episode_steps > 0,
            "max_episode_steps",
            self.max_episode_steps,
            "None or a positive integer",
        )


def _require_maniskill() -> None:
    if importlib.util.find_spec("mani_skill") is None:
        raise ImportError("ManiSkill is not installed: pip install mani-skill==3.0.1 (see pyproject.toml)")


def _action_layout(controller) -> tuple[str, ...]:
    """One name per action dim of a ManiSkill agent's controller: an absolute joint-position target
    (a ``PDJointPosController`` without delta or normalization, e.g. ``pd_joint_pos``'s arm) is named
    after its joint, as in ``state_layout``; every other dim ``<controller>/<i>`` (``arm/0``, ``gripper/0``)."""
    from mani_skill.agents.controllers import PDJointPosController

    names: list[str] = []
    for uid, part in getattr(controller, "controllers", {"action": controller}).items():
        n = int(np.prod(part.single_action_space.shape))
        cfg = part.config
        if type(part) is PDJointPosController and not cfg.use_delta and not cfg.normalize_action:
            names += [joint.name for joint in part.joints]
        else:
            names += [f"{uid}/{i}" for i in range(n)]
    return tuple(names)


class ManiSkillWrapper(_EnvWrapper):
    """Wraps a built ManiSkill3 env (``num_envs=1``, an ``rgb`` obs mode) as a TorchRL env.

    Args:
        env: the ManiSkill env from ``gym.make(..., obs_mode="rgb" or "rgb+depth")``.
        cameras: cameras to serve, in this order (default: every camera of the env).
        instruction: the language instruction served with every step.
        max_episode_steps: episode budget (``truncated`` once reached); ``None`` keeps the env's.
        depth: serve metric depth (the env's obs mode must include depth).
        camera_params: serve intrinsics and extrinsics.
        oracle: append the task objects' true poses to the state (:data:`ORACLE_OBJECTS`).

    Attributes:
        camera_names, image_size, camera_zoom (none), state_layout, action_dim, action_layout, instruction, max_episode_steps.
    """

    camera_zoom: ClassVar[Mapping[str, float]] = MappingProxyType({})  # cameras served as ManiSkill renders them

    git_url = "https://github.com/haosulab/ManiSkill"
    libname = "mani_skill"

    def __init__(self, env=None, **kwargs):
        if env is not None:
            kwargs["env"] = env
        super().__init__(**kwargs)

    # -- _EnvWrapper hooks ------------------------------------------------------------------
    def _check_kwargs(self, kwargs: dict) -> None:
        if "env" not in kwargs:
            raise TypeError("ManiSkillWrapper needs env=<a ManiSkill env>")
        env = kwargs["env"]
        base = getattr(env, "unwrapped", env)
        if not hasattr(base, "get_state_dict") or not hasattr(base, "_sensors"):
            raise TypeError(f"env={env!r} is not a ManiSkill3 env (expected a mani_skill BaseEnv)")
        if getattr(base, "num_envs", 1) != 1:
            raise ConfigError(
                f"env.num_envs={base.num_envs} is invalid: expected 1 (batch with make_batched_env)"
            )
        cameras = kwargs.get("cameras")
        if "rgb" not in str(base.obs_mode) and not (cameras is not None and len(cameras) == 0):
            raise ConfigError(f"env obs_mode={base.obs_mode!r} is invalid: expected 'rgb' or 'rgb+depth' "
                              "(or cameras=() for a state-only env)")
        if kwargs.get("depth") and "depth" not in str(base.obs_mode):
            raise ConfigError(
                f"depth=True needs an obs_mode with depth, got obs_mode={base.obs_mode!r}: use 'rgb+depth'"
            )

    def _build_env(
        self,
        env,
        cameras: Sequence[str] | None = None,
        instruction: str = "",
        max_episode_steps: int | None = None,
        depth: bool = False,
        camera_params: bool = True,
        oracle: bool = False,
    ):
        base = env.unwrapped
        available = tuple(base._sensors)
        cameras = tuple(cameras) if cameras is not None else available
        missing = [c for c in cameras if c not in available]
        if missing:
            raise ConfigError(
                f"cameras {missing} are not on {base.spec.id if base.spec else type(base).__name__}: it has "
                f"{available} (hand_camera needs robot_uids='panda_wristcam'; add others with extra_cameras)"
            )
        # (): no image is served, and the size is the sensors' (the one a camera policy would see)
        sizes = {(base._sensors[c].config.height, base._sensors[c].config.width) for c in cameras or available[:1]}
        if len(sizes) != 1:
            raise ConfigError(f"cameras {cameras} have different image sizes {sorted(sizes)}: expected one size")
        self.camera_names = cameras
        self.image_size = sizes.pop()
        # The oracle entries' names, and per object (its actor, the indices of its raw pose served)
        self._oracle_layout, self._oracle = (), ()
        if oracle:
            env_id = base.spec.id if base.spec else type(base).__name__
            self._oracle_layout = oracle_layout(env_id)  # a clear error for a task without the oracle observation
            # by attribute name: a reconfiguration (ManiSkillConfig.reconfiguration_freq) builds new actors
            self._oracle = tuple((attr, [_POSE_COORDINATES.index(c) for c in coords])
                                 for _, attr, coords in ORACLE_OBJECTS[env_id])
        self.instruction = instruction
        self.depth = bool(depth)
        self.camera_params = bool(camera_params)
        if max_episode_steps is None:
            max_episode_steps = getattr(getattr(env, "spec", None), "max_episode_steps", None)
            if max_episode_steps is None:
                from mani_skill.utils.registration import REGISTERED_ENVS

                reg = REGISTERED_ENVS.get(base.spec.id if base.spec else "")
                max_episode_steps = getattr(reg, "max_episode_steps", None)
        self.max_episode_steps = max_episode_steps
        self._elapsed = 0
        self._next_seed: int | None = None
        self._episode_seed = -1
        return env

    def _make_specs(self, env) -> None:
        base = env.unwrapped
        joints = tuple(j.name for j in base.agent.robot.get_active_joints())
        self._has_tcp = hasattr(base.agent, "tcp")
        self.state_layout = joints + (_TCP_LAYOUT if self._has_tcp else ()) + self._oracle_layout
        space = base.single_action_space
        self.action_dim = int(np.prod(space.shape))
        self.action_layout = _action_layout(base.agent.controller)
        self.action_spec = action_spec(space.low, space.high)
        self.observation_spec = observation_spec(
            self.camera_names,
            self.image_size,
            len(self.state_layout),
            depth=self.depth,
            camera_params=self.camera_params,
            instruction=self.instruction,
        )
        self.reward_spec = reward_spec()
        self.done_spec = done_spec()

    def _init_env(self) -> None:
        return None

    def _set_seed(self, seed: int | None) -> None:
        # The next reset uses `seed`, the one after `seed + 1`, and so on.
        self._next_seed = None if seed is None else int(seed)

    # -- stepping ---------------------------------------------------------------------------
    def _reset(
        self, tensordict: TensorDictBase | None = None, *, seed: int | None = None, **kwargs
    ) -> TensorDictBase:
        seed, self._next_seed = reset_seed(tensordict, self._next_seed, seed)
        obs, info = self._env.reset(seed=seed)
        self._elapsed = 0
        self._episode_seed = -1 if seed is None else seed
        return reset_output(self._observation(obs, info))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION).to(torch.float32).reshape(1, -1)
        obs, reward, terminated, truncated, info = self._env.step(action)
        self._elapsed += 1
        terminated = bool(torch.as_tensor(terminated).reshape(-1)[0])
        truncated = bool(torch.as_tensor(truncated).reshape(-1)[0])
        if self.max_episode_steps is not None and self._elapsed >= self.max_episode_steps:
            truncated = True
        return step_output(self._observation(obs, info), reward=reward, terminated=terminated, truncated=truncated)

    def _observation(self, obs: Mapping, info: Mapping) -> TensorDict:
        """Squeezes ManiSkill's leading dim of 1 into this project's schema."""
        images, depths, calib = {}, {}, {}
        for cam in self.camera_names:
            data = obs["sensor_data"][cam]
            images[cam] = hwc_to_chw(data["rgb"][0].cpu().numpy())  # [3, H, W] uint8
            if self.depth:
                mm = data["depth"][0, ..., 0].cpu().numpy()  # [H, W] int16 millimetres
                depths[cam] = torch.from_numpy(mm.astype(np.float32) * np.float32(1e-3))  # [H, W] metres
            if self.camera_params:
                param = obs["sensor_param"][cam]
                extrinsic = torch.eye(4)
                extrinsic[:3] = param["extrinsic_cv"][0].cpu()
                calib[cam] = (param["intrinsic_cv"][0].float().cpu(), extrinsic)
        state = [obs["agent"]["qpos"][0]]
        if self._has_tcp:
            state.append(self._env.unwrapped.agent.tcp.pose.raw_pose[0])
        for attr, coordinates in self._oracle:
            state.append(getattr(self._env.unwrapped, attr).pose.raw_pose[0, coordinates])
        return observation_tensordict(
            images,
            torch.cat(state),
            success=info.get("success", False),
            seed=self._episode_seed,
            instruction=self.instruction,
            depths=depths if self.depth else None,
            calibration=calib if self.camera_params else None,
            device=self.device,
        )

    @property
    def simulator(self):
        """The ManiSkill (gymnasium) env this wraps, stepped as it is by :meth:`_step`."""
        return self._env

    # -- simulator state (demo replay) -------------------------------------------------------
    def get_sim_state(self) -> dict:
        """ManiSkill's state dict (actors and articulations) of the current scene."""
        return self._env.unwrapped.get_state_dict()

    def set_sim_state(self, state: dict) -> None:
        """Restores a state from :meth:`get_sim_state`."""
        self._env.unwrapped.set_state_dict(state)

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._elapsed


class ManiSkillEnv(ManiSkillWrapper):
    """Builds a ManiSkill3 env by id and wraps it (see :class:`ManiSkillWrapper`).

    Args:
        env_id: a registered ManiSkill id, e.g. ``"PickCube-v1"``.
        instruction: the language instruction (the task registry passes the task's).
        extra_cameras: static cameras to add by pose, ``{name: CameraPose}``; they are served
            only if also listed in ``cameras``.
        **config: fields of :class:`ManiSkillConfig` (``cameras``, ``image_size``, ``depth``,
            ``control_mode``, ...), or ``config=ManiSkillConfig(...)``.
    """

    def __init__(
        self,
        env_id: str,
        *,
        instruction: str = "",
        extra_cameras: Mapping[str, CameraPose] | None = None,
        config: ManiSkillConfig | None = None,
        device=None,
        **config_fields: Any,
    ):
        if config is None:
            config = ManiSkillConfig(**config_fields)
        elif config_fields:
            config = config.replace(**config_fields)
        self.config = config
        self.env_id = env_id
        super().__init__(
            env=self._make_maniskill(env_id, config, dict(extra_cameras or {})),
            cameras=config.cameras,
            instruction=instruction,
            max_episode_steps=config.max_episode_steps,
            depth=config.depth,
            camera_params=config.camera_params and bool(config.cameras),
            oracle=config.oracle,
            device=device,
        )

    @staticmethod
    def _make_maniskill(env_id: str, config: ManiSkillConfig, extra_cameras: dict[str, CameraPose]):
        _require_maniskill()
        from geoalign_rl.rendering import configure_rendering, maniskill_backends

        configure_rendering()
        import gymnasium as gym
        import mani_skill.envs  # noqa: F401  (registers the tasks)
        from mani_skill.utils.registration import REGISTERED_ENVS

        if env_id not in REGISTERED_ENVS:
            import difflib

            close = difflib.get_close_matches(env_id, list(REGISTERED_ENVS), n=5)
            raise ConfigError(f"ManiSkill has no env {env_id!r}; close matches: {close}")
        sim_backend, render_backend = maniskill_backends(config.backend)
        supported = tuple(REGISTERED_ENVS[env_id].cls.SUPPORTED_REWARD_MODES)
        reward_mode = config.reward_mode or ("normalized_dense" if "normalized_dense" in supported else "sparse")
        if reward_mode not in supported:
            raise ConfigError(f"reward_mode={reward_mode!r} is invalid for {env_id}: expected one of {supported}")
        robot = config.robot_uids or ("panda_wristcam" if "hand_camera" in config.cameras else None)
        h, w = config.image_size
        kwargs = dict(
            obs_mode=("rgb+depth" if config.depth else "rgb") if config.cameras else "state_dict",
            control_mode=config.control_mode,
            reward_mode=reward_mode,
            sim_backend=sim_backend,
            render_backend=render_backend,
            sensor_configs=dict(width=w, height=h),
            num_envs=1,
        )
        if config.reconfiguration_freq is not None:  # None: the task's own
            kwargs["reconfiguration_freq"] = config.reconfiguration_freq
        if robot is not None:
            kwargs["robot_uids"] = robot
        if config.max_episode_steps is not None:
            kwargs["max_episode_steps"] = config.max_episode_steps
        if not extra_cameras:
            return gym.make(env_id, **kwargs)
        # A camera by pose: subclass the task and extend its default sensors, as ManiSkill does.
        from mani_skill.sensors.camera import CameraConfig
        from mani_skill.utils import sapien_utils

        base_cls = REGISTERED_ENVS[env_id].cls
        added = [
            CameraConfig(name, sapien_utils.look_at(list(p.eye), list(p.target)), w, h, p.fov, 0.01, 100)
            for name, p in extra_cameras.items()
        ]

        def _default_sensor_configs(self):
            configs = base_cls._default_sensor_configs.fget(self)  # type: ignore[attr-defined]
            configs = list(configs) if isinstance(configs, (list, tuple)) else [configs]
            return configs + added

        cls = type(base_cls.__name__, (base_cls,), {"_default_sensor_configs": property(_default_sensor_configs)})
        kwargs.pop("max_episode_steps", None)
        env = cls(**{**REGISTERED_ENVS[env_id].default_kwargs, **kwargs})
        env.spec = REGISTERED_ENVS[env_id].gym_spec if hasattr(REGISTERED_ENVS[env_id], "gym_spec") else None
        return env
