"""A base for MuJoCo tasks as TorchRL environments, with fast offscreen multi-camera rendering.

:class:`MujocoEnv` owns an ``MjModel``/``MjData`` pair (wrapped in :class:`MujocoPhysics`), steps
the physics ``n_substeps`` times per control step, renders every served camera each step and
serves the schema of :mod:`geoalign_rl.envs.schema`. A subclass (:class:`~geoalign_rl.envs.aloha.AlohaEnv`)
fills in the robot: the model, the action, the proprioceptive state, and a task's
initialization, evaluation and reward.

**Rendering.** Offscreen through ``MUJOCO_GL=egl`` (default) or ``osmesa``; both work on CPU
through Mesa's llvmpipe. MuJoCo's defaults (4x multisampling, shadows) make software rendering
about 50x slower, so ``fast_render=True`` (the default) sets ``model.vis.quality.offsamples = 0``
before the renderers are made and turns shadows off (``model.light_castshadow[:] = 0``). Images
stay right: geometry, colours and transparency are unchanged; edges are aliased and there are no
shadows. Set ``fast_render=False`` for MuJoCo's look on a GPU. Renderers are closed explicitly in
:meth:`MujocoEnv.close` (EGL and OSMesa print errors when they are garbage-collected at exit).

**Frames on demand.** ``render_every=k`` renders the cameras only at the steps ``0, k, 2k, ...`` of an
episode (counted from its reset) and serves the last frames (images, depth, calibration) at the steps
in between. A policy that reads images only when it replans every ``k`` steps (``geoalign eval
--skip-unread-frames``) then runs the same episodes, bit for bit, with ``1/k`` of the rendering: the
physics, the state, the reward and the success never depend on what was rendered.

**Divergence.** When the physics diverges (MuJoCo's "Nan, Inf or huge value in QPOS/QVEL/QACC" warnings,
e.g. under random absolute joint targets on gym-aloha's arms) MuJoCo resets the state; the step
then ends the episode as ``truncated`` with ``last_info["physics_diverged"] = True``. MuJoCo's
warnings go to this module's logger (unless the user installed a handler), not to stdout and
``./MUJOCO_LOG.TXT``.

**Cameras.** Intrinsics follow from the camera's ``fovy`` (square pixels, principal point at the
image centre); the extrinsic is world -> OpenCV camera (x right, y down, z forward), derived from
MuJoCo's camera frame (looking down -z, y up): :func:`camera_calibration`, which LIBERO's env uses
too. Depth is MuJoCo's linearized z-depth in metres.

**Shared with subclasses and other MuJoCo envs.** :func:`import_mujoco` imports MuJoCo with this
project's render backend and warning handler; ``physics.mujoco`` is that module.

Example:
    >>> import mujoco
    >>> class Ball(MujocoEnv):
    ...     state_layout = ("z",)
    ...     def _build_model(self):
    ...         return mujoco.MjModel.from_xml_string(
    ...             '<mujoco><worldbody><camera name="cam" pos="0 -1 0.3" xyaxes="1 0 0 0 0.3 1"/>'
    ...             '<body name="ball" pos="0 0 0.5"><freejoint name="free"/>'
    ...             '<geom name="ball" size="0.05"/></body><geom name="floor" type="plane" size="1 1 .1"/>'
    ...             '</worldbody></mujoco>')
    ...     def _state(self):
    ...         return self.physics.data.qpos[2:3]
    >>> env = Ball(MujocoConfig(cameras=("cam",), image_size=(16, 16), max_episode_steps=2))
    >>> td = env.rollout(5)
    >>> td.shape, td["observation", "image", "cam"].dtype, bool(td["next", "truncated"][-1])
    (torch.Size([2]), torch.uint8, True)
    >>> env.close()
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.envs.schema import action_spec, as_image_size, done_spec, observation_spec, reward_spec, unnamed_action_layout
from geoalign_rl.envs.schema import action_array, hwc_to_chw, observation_tensordict, reset_output, reset_seed, step_output
from geoalign_rl.progress import get_logger

__all__ = ["MujocoConfig", "MujocoEnv", "MujocoPhysics", "fast_render_settings", "import_mujoco", "camera_calibration"]

log = get_logger(__name__)


def import_mujoco():
    """The ``mujoco`` module, imported after the render backend is set; its warnings go to this logger."""
    from geoalign_rl.rendering import configure_rendering

    configure_rendering()  # MUJOCO_GL for whoever imports mujoco next; the renderers choose their own context
    import mujoco

    if mujoco.get_mju_user_warning() is None:
        # MuJoCo's default prints warnings and appends them to ./MUJOCO_LOG.TXT; log them instead.
        mujoco.set_mju_user_warning(lambda message: log.warning("MuJoCo: %s", message))
    return mujoco


def fast_render_settings(model) -> None:
    """The fast software-rendering settings: no multisampling, no shadows (call before rendering)."""
    model.vis.quality.offsamples = 0
    model.light_castshadow[:] = 0


def camera_calibration(model, data, cam_id: int, image_size: tuple[int, int], *, rotate180: bool = False):
    """OpenCV intrinsic ``[3, 3]`` and world -> camera extrinsic ``[4, 4]`` (float32) of camera ``cam_id``.

    ``model`` / ``data`` are the raw ``MjModel`` / ``MjData``; ``image_size`` is the served
    ``(H, W)``; ``rotate180`` gives the calibration of the image turned 180 degrees about the
    optical axis (LIBERO's ``image_flip="rotate180"``).
    """
    h, w = image_size
    f = 0.5 * h / math.tan(math.radians(model.cam_fovy[cam_id]) / 2)
    intrinsic = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], dtype=torch.float32)
    rot_gl = data.cam_xmat[cam_id].reshape(3, 3)  # camera -> world, OpenGL axes
    rot_cv = rot_gl @ np.diag([1.0, -1.0, -1.0])  # camera -> world, OpenCV axes
    if rotate180:
        rot_cv = rot_cv @ np.diag([-1.0, -1.0, 1.0])
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = rot_cv.T
    extrinsic[:3, 3] = -rot_cv.T @ data.cam_xpos[cam_id]
    return intrinsic, torch.as_tensor(extrinsic, dtype=torch.float32)


class MujocoPhysics:
    """An ``MjModel`` and its ``MjData`` with the look-ups tasks need (named bodies, contacts, poses).

    ``physics.model`` and ``physics.data`` are the raw MuJoCo objects; named access works as in
    MuJoCo's bindings (``physics.data.body("box").xpos``); ``physics.mujoco`` is the ``mujoco``
    module (from :func:`import_mujoco`) for the functions these methods do not cover.
    """

    def __init__(self, model, data=None):
        mujoco = import_mujoco()
        self.model = model
        self.data = data if data is not None else mujoco.MjData(model)
        self.mujoco = mujoco

    def forward(self) -> None:
        """Recomputes positions and contacts after qpos/mocap were written (``mj_forward``)."""
        self.mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        """Advances the physics ``n`` timesteps."""
        self.mujoco.mj_step(self.model, self.data, nstep=n)

    def reset(self) -> None:
        """Resets the state to the model's defaults (``mj_resetData``)."""
        self.mujoco.mj_resetData(self.model, self.data)

    def body_pos(self, name: str) -> np.ndarray:
        """World position of body ``name`` (a copy)."""
        return self.data.body(name).xpos.copy()

    def body_quat(self, name: str) -> np.ndarray:
        """World orientation (w, x, y, z) of body ``name`` (a copy)."""
        return self.data.body(name).xquat.copy()

    def set_free_pose(self, joint: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Places the free joint ``joint`` at ``pos`` / ``quat`` and zeroes its velocity."""
        j = self.data.joint(joint)
        j.qpos[:3] = pos
        j.qpos[3:7] = quat
        j.qvel[:] = 0.0

    def contacts(self) -> set[tuple[str, str]]:
        """Geom name pairs in contact now, each pair in both orders."""
        pairs = set()
        for c in self.data.contact[: self.data.ncon]:
            a = self.model.geom(c.geom1).name
            b = self.model.geom(c.geom2).name
            pairs.add((a, b))
            pairs.add((b, a))
        return pairs

    def in_contact(self, geom_a: str, geom_b: str) -> bool:
        """Whether geoms ``geom_a`` and ``geom_b`` touch."""
        return (geom_a, geom_b) in self.contacts()


@dataclass
class MujocoConfig(PresetConfig):
    """Settings shared by MuJoCo envs."""

    # What the policy sees.
    cameras: tuple[str, ...] | None = None  # served camera names, in this order; None: the subclass's
    #   default; () serves no image at all (a state-only policy, e.g. with the oracle state)
    image_size: tuple[int, int] = (128, 128)  # (H, W) of every camera
    # Optical zoom per served camera, {name: factor}: the camera's vertical field of view narrowed so
    # its image shows the central 1/factor of the original view at the same pixel count (what a render
    # at factor x image_size, center-cropped to image_size, shows); depth and intrinsics follow.
    camera_zoom: dict[str, float] = field(default_factory=dict)
    depth: bool = False  # also serve metric depth per camera
    camera_params: bool = True  # also serve intrinsics / extrinsics per camera
    # Time.
    control_hz: float = 20.0  # control steps per second (physics runs n_substeps per step)
    max_episode_steps: int | None = None  # episode budget; None: the task's
    terminate_on_success: bool = True  # terminated=True once the task's success holds
    # Rendering.
    fast_render: bool = True  # offsamples=0 and no shadows (about 50x faster in software)
    render_every: int = 1  # render at episode steps 0, k, 2k, ...; serve the last frames in between

    PRESETS: ClassVar[dict] = {
        # Paper, training configuration table: 224 x 224 images, 20 Hz control.
        "paper": {"image_size": (224, 224), "control_hz": 20.0},
        "cpu": {},
    }

    def __post_init__(self):
        self.image_size = as_image_size(self.image_size)
        if self.cameras is not None:
            self.cameras = tuple(self.cameras)
        check(self.cameras is None or len(set(self.cameras)) == len(self.cameras), "cameras", self.cameras, "distinct names")
        check(isinstance(self.camera_zoom, Mapping) and all(
            isinstance(z, (int, float)) and not isinstance(z, bool) and math.isfinite(z) and z > 0
            for z in self.camera_zoom.values()), "camera_zoom", self.camera_zoom,
            "a mapping of camera name to a positive zoom factor, e.g. {'cam_high': 2.0}")
        self.camera_zoom = {str(c): float(z) for c, z in self.camera_zoom.items()}
        check(self.cameras is None or set(self.camera_zoom) <= set(self.cameras), "camera_zoom", self.camera_zoom,
              f"zoom factors for served cameras only ({self.cameras})")
        check(self.control_hz > 0, "control_hz", self.control_hz, "a positive rate in Hz")
        check(
            self.max_episode_steps is None or self.max_episode_steps > 0,
            "max_episode_steps",
            self.max_episode_steps,
            "None or a positive integer",
        )
        check(isinstance(self.render_every, int) and not isinstance(self.render_every, bool) and self.render_every >= 1,
              "render_every", self.render_every, "a positive integer (1 renders every step)")


class MujocoEnv(EnvBase):
    """Base MuJoCo TorchRL env; subclasses implement the hooks below.

    Hooks: :meth:`_build_model` (required), :meth:`_state` (required) with the class attribute
    ``state_layout``, :meth:`_action_bounds`, :meth:`_apply_action`, :meth:`_initialize_episode`,
    :meth:`_evaluate`, :meth:`_reward`; ``camera_aliases`` maps a served camera name to the
    model's camera name; ``default_cameras`` is used when the config lists none.
    """

    state_layout: tuple[str, ...] = ()
    camera_aliases: ClassVar[Mapping[str, str]] = {}
    default_cameras: ClassVar[tuple[str, ...]] = ()
    default_max_episode_steps: int | None = None

    def __init__(self, config: MujocoConfig | None = None, *, instruction: str = "", device=None):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.config = config if config is not None else MujocoConfig()
        self.instruction = instruction
        import_mujoco()  # the render backend and MuJoCo's warning handler, before the model is built
        model = self._build_model()
        if self.config.fast_render:
            fast_render_settings(model)
        self.physics = MujocoPhysics(model)
        self.camera_names = tuple(self.default_cameras) if self.config.cameras is None else self.config.cameras
        model_cams = [model.camera(i).name for i in range(model.ncam)]
        self._camera_ids = []
        for cam in self.camera_names:
            name = self.camera_aliases.get(cam, cam)
            if name not in model_cams:
                served = sorted(set(self.camera_aliases) | set(model_cams))
                raise ConfigError(f"camera {cam!r} is not in the model: expected one of {served}")
            self._camera_ids.append(model.camera(name).id)
        unknown = sorted(set(self.config.camera_zoom) - set(self.camera_names))
        if unknown:
            raise ConfigError(f"camera_zoom names {unknown}: expected served cameras ({list(self.camera_names)})")
        self.camera_zoom = dict(self.config.camera_zoom)
        for cam, cam_id in zip(self.camera_names, self._camera_ids):
            if cam in self.camera_zoom:  # narrower field of view: tan(fovy / 2) divided by the factor
                half = math.atan(math.tan(math.radians(model.cam_fovy[cam_id]) / 2) / self.camera_zoom[cam])
                model.cam_fovy[cam_id] = math.degrees(2 * half)
        self.image_size = self.config.image_size
        substeps = 1.0 / (self.config.control_hz * model.opt.timestep)
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ConfigError(
                f"control_hz={self.config.control_hz} is invalid: expected a rate whose period is a "
                f"whole number of physics timesteps ({model.opt.timestep} s)"
            )
        self.n_substeps = int(round(substeps))
        self.max_episode_steps = self.config.max_episode_steps or self.default_max_episode_steps
        h, w = self.image_size
        if h > model.vis.global_.offheight or w > model.vis.global_.offwidth:
            model.vis.global_.offheight = max(h, model.vis.global_.offheight)
            model.vis.global_.offwidth = max(w, model.vis.global_.offwidth)
        self._renderer = self._depth_renderer = None
        from geoalign_rl.rendering import mujoco_renderer

        try:
            # The renderers get an offscreen context chosen here (EGL, else OSMesa), not the one MuJoCo
            # picked from MUJOCO_GL at its import, so the import order does not matter.
            if self.camera_names:  # state only (no camera): no renderer, no GL context needed
                self._renderer = mujoco_renderer(model, h, w)
            if self.config.depth and self.camera_names:
                self._depth_renderer = mujoco_renderer(model, h, w)
                self._depth_renderer.enable_depth_rendering()
        except Exception as error:  # mujoco.FatalError or RuntimeError: no OpenGL context
            raise RuntimeError(f"{type(self).__name__} cannot render its cameras {self.camera_names}: {error}") from error
        self._elapsed = 0
        self._frames: tuple[dict, dict, dict] | None = None  # the last rendered (images, depths, calibration)
        self._next_seed: int | None = None
        self._episode_seed = -1
        self._last_info: dict[str, Any] = {}

        low, high = self._action_bounds()
        self.action_dim = int(low.shape[0])
        self.action_spec = action_spec(low, high)
        self.observation_spec = observation_spec(
            self.camera_names,
            self.image_size,
            len(self.state_layout),
            depth=self.config.depth,
            camera_params=self.config.camera_params,
            instruction=self.instruction,
        )
        self.reward_spec = reward_spec()
        self.done_spec = done_spec()

    # -- hooks --------------------------------------------------------------------------------
    def _build_model(self):
        """Returns the compiled ``MjModel``."""
        raise NotImplementedError

    def _state(self) -> np.ndarray:
        """The proprioceptive state, one value per ``state_layout`` entry."""
        raise NotImplementedError

    @property
    def action_layout(self) -> tuple[str, ...]:
        """One name per action dim (see ``geoalign_rl.envs.ENV_ATTRIBUTES``); the default names none."""
        return unnamed_action_layout(self.action_dim)

    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the action; the default is the actuators' control ranges."""
        model = self.physics.model
        return model.actuator_ctrlrange[:, 0].copy(), model.actuator_ctrlrange[:, 1].copy()

    def _apply_action(self, action: np.ndarray) -> None:
        """Writes ``action`` into the simulation (default: ``data.ctrl``)."""
        self.physics.data.ctrl[:] = action

    def _initialize_episode(self, rng: np.random.Generator) -> None:
        """Sets the initial scene of an episode (after ``mj_resetData``)."""

    def _evaluate(self) -> dict[str, Any]:
        """``{"success": bool, ...components}`` of the current state."""
        return {"success": False}

    def _reward(self, info: dict[str, Any]) -> float:
        """The reward of the step that produced ``info``."""
        return 0.0

    def simulate(self, action: np.ndarray) -> tuple[np.ndarray, dict[str, Any], float]:
        """One control step without TorchRL and without rendering: ``(state, evaluation, reward)``.

        Writes ``action``, runs ``n_substeps`` of physics and evaluates the task, as :meth:`_step`
        does, but counts no step and checks no divergence (``benchmarks/env_throughput.py`` times
        the adapter against it).
        """
        self._apply_action(action)
        self.physics.step(self.n_substeps)
        info = self._evaluate()
        return self._state(), info, float(self._reward(info))

    # -- EnvBase ------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # The next reset uses `seed`, the one after `seed + 1`, and so on.
        self._next_seed = None if seed is None else int(seed)

    def _reset(
        self, tensordict: TensorDictBase | None = None, *, seed: int | None = None, **kwargs
    ) -> TensorDictBase:
        seed, self._next_seed = reset_seed(tensordict, self._next_seed, seed)
        self._episode_seed = -1 if seed is None else seed
        physics = self.physics
        physics.reset()
        self._initialize_episode(np.random.default_rng(seed))
        physics.forward()
        self._elapsed = 0
        self._last_info = self._evaluate()
        return reset_output(self._observation(self._last_info))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._apply_action(action_array(tensordict))
        data = self.physics.data
        count, expected_time = self._divergence_count(), data.time + self.n_substeps * self.physics.model.opt.timestep
        self.physics.step(self.n_substeps)
        self._elapsed += 1
        # MuJoCo resets the state (time included) when the physics diverges: the episode cannot go on.
        diverged = self._divergence_count() != count or data.time < expected_time - 1e-9
        info = self._evaluate()
        info["physics_diverged"] = diverged
        self._last_info = info
        reward = float(self._reward(info))
        terminated = bool(info.get("success", False)) and self.config.terminate_on_success and not diverged
        truncated = diverged or (self.max_episode_steps is not None and self._elapsed >= self.max_episode_steps)
        return step_output(self._observation(info), reward=reward, terminated=terminated, truncated=truncated)

    def _divergence_count(self) -> int:
        """MuJoCo's bad qpos/qvel/qacc warning counters (its auto-reset zeroes them, then counts 1)."""
        w, warning = self.physics.mujoco.mjtWarning, self.physics.data.warning
        return sum(int(warning[k].number) for k in (w.mjWARN_BADQPOS, w.mjWARN_BADQVEL, w.mjWARN_BADQACC))

    def _render_frames(self) -> tuple[dict, dict, dict]:
        """``(images, depths, calibration)`` of every served camera now, by camera name."""
        images, depths, calib = {}, {}, {}
        model, data = self.physics.model, self.physics.data
        for cam, cam_id in zip(self.camera_names, self._camera_ids):
            self._renderer.update_scene(data, camera=cam_id)
            images[cam] = hwc_to_chw(self._renderer.render())  # [3, H, W] uint8
            if self._depth_renderer is not None:
                self._depth_renderer.update_scene(data, camera=cam_id)
                depths[cam] = torch.from_numpy(self._depth_renderer.render().astype(np.float32))  # [H, W] m
            if self.config.camera_params:
                calib[cam] = camera_calibration(model, data, cam_id, self.image_size)
        return images, depths, calib

    def _observation(self, info: dict[str, Any]) -> TensorDict:
        if self._frames is None or self._elapsed % self.config.render_every == 0:
            self._frames = self._render_frames()
        images, depths, calib = self._frames
        if self.config.render_every > 1:  # the frames may be served again: hand out copies
            images, depths = ({k: v.clone() for k, v in d.items()} for d in (images, depths))
            calib = {k: (K.clone(), E.clone()) for k, (K, E) in calib.items()}
        return observation_tensordict(
            images,
            self._state(),
            success=bool(info.get("success", False)),
            seed=self._episode_seed,
            instruction=self.instruction,
            depths=depths if self._depth_renderer is not None else None,
            calibration=calib if self.config.camera_params else None,
        )

    @property
    def elapsed_steps(self) -> int:
        """Control steps taken in the current episode."""
        return self._elapsed

    @property
    def last_info(self) -> dict[str, Any]:
        """The task's evaluation after the last reset or step (success and its components)."""
        return dict(self._last_info)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for name in ("_renderer", "_depth_renderer"):
            renderer = self.__dict__.get(name)
            if renderer is not None:
                renderer.close()
                self.__dict__[name] = None
        super().close(raise_if_closed=raise_if_closed)
