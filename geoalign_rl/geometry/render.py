"""Rendering robot-domain RGB-D datasets from this project's simulated cameras (ManiSkill, MuJoCo).

The paper post-trains on real RGB-D frames of robot workspaces; here the same pipeline runs on frames
rendered on the CPU with randomized robot and object poses:

* ``maniskill``: ManiSkill 3 tabletop tasks (``PickCube-v1``, ``StackCube-v1``, ...) with the
  ``panda_wristcam`` robot, so every frame pair has the task's fixed ``base_camera`` and the moving
  ``hand_camera``. Each episode is a ``reset(seed)`` (the task's own object randomization); each frame
  sets a random arm configuration (rest pose plus Gaussian noise, clipped to the joint limits) and
  renders. Depth comes as int16 millimetres (0 = no hit), converted to metres. ManiSkill gives no
  pixel classes here: its frames are ``UNLABELLED``.
* ``mujoco``: the ALOHA bimanual ViperX scene (``gym-aloha``'s MJCF, the ``aloha`` extra), rendered
  with MuJoCo's fast offscreen settings (no MSAA, no shadows), one camera per frame. ``objects``
  picks what stands on the table:

  * ``fixed``: a glass bottle (16 thin transparent walls), a thin rod and the red cube, with random
    positions, joint angles and jittered camera positions;
  * ``library``: a new scene per episode (:mod:`~geoalign_rl.geometry.mujoco_scene`): random objects
    of the object library (transparent, thin, reflective and opaque kinds; random sizes, colours and
    textures), random lights, table and floor, cameras jittered or looking at an object from a
    random pose, random arm poses.

  ``held_out_objects`` more MuJoCo episodes show the policy evaluation's props in their tasks'
  layouts instead (:data:`~geoalign_rl.geometry.object_library.HELD_OUT_LAYOUTS`): they form the
  dataset's ``test_objects`` split and appear in no other. Depth beyond ``max_depth`` (the sky) is
  invalid. The segmentation gives each pixel's class (``classes.npy``: scene, opaque, transparent,
  thin, reflective) and the transparent and thin-object masks of the raw depth.

With ``raw_depth=True`` each frame also stores :func:`~geoalign_rl.geometry.raw_depth.simulate_raw_depth`
of its ground truth (glass holes, thin-object and edge dropout, noise).

Episodes are numbered (ManiSkill first, then MuJoCo, then the held-out episodes), each rendered from
its own random stream (``seed``, episode), and written ``shard_size`` at a time
(:class:`~geoalign_rl.geometry.shards.ShardedRGBDWriter`): a killed render resumes at its first
missing shard when the same command runs again, and gives the same dataset as an uninterrupted one.

Example (``cpu`` and ``large`` preset sizes; see ``geoalign geometry render --help``):
    >>> cfg = RenderConfig.from_preset("cpu", source="mujoco", episodes=4)
    >>> cfg.frames_per_episode, cfg.height, cfg.frame_count()
    (6, 160, 24)
    >>> large = RenderConfig.from_preset("large")
    >>> large.objects, large.held_out_objects, large.frame_count() >= 20_000
    ('library', 200, True)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.geometry.dataset import PIXEL_CLASSES, UNLABELLED, FrameBuffer, RGBDDataset
from geoalign_rl.geometry.mujoco_scene import (
    FREE_CAMERA,
    Scene,
    SceneConfig,
    build_scene_model,
    jitter_cameras,
    sample_arm_pose,
    sample_scene,
    sample_view,
)
from geoalign_rl.geometry.raw_depth import RawDepthConfig, simulate_raw_depth
from geoalign_rl.geometry.shards import ShardedRGBDWriter
from geoalign_rl.progress import get_logger, progress

__all__ = ["RenderConfig", "PlannedEpisode", "plan_episodes", "render_dataset", "SOURCES", "OBJECTS", "MANISKILL_VIEWS"]

SOURCES = ("maniskill", "mujoco", "mixed")
OBJECTS = ("fixed", "library")
# Frames per ManiSkill step: panda_wristcam has two cameras (base_camera, hand_camera).
MANISKILL_VIEWS = 2
log = get_logger(__name__)


@dataclass
class RenderConfig(PresetConfig):
    """What :func:`render_dataset` renders."""

    # Scenes: "maniskill", "mujoco" or "mixed" (maniskill_fraction of the episodes ManiSkill, the
    # rest MuJoCo) and, for ManiSkill, the task ids cycled over episodes.
    source: str = "maniskill"
    tasks: tuple[str, ...] = ("PickCube-v1", "StackCube-v1", "PushCube-v1", "PegInsertionSide-v1", "LiftPegUpright-v1")
    maniskill_fraction: float = 0.5
    # MuJoCo objects: "fixed" (glass bottle, thin rod, red cube) or "library" (random scenes of
    # mujoco_scene, randomized by `scene`), and the held-out episodes with the evaluation's props
    # (the test_objects split; library only), rendered on top of `episodes`.
    objects: str = "fixed"
    held_out_objects: int = 0
    scene: SceneConfig = field(default_factory=SceneConfig)
    # Amount: episodes (independent scene randomizations) and frames rendered in each.
    episodes: int = 40
    frames_per_episode: int = 8
    # Camera image size (pixels).
    width: int = 160
    height: int = 160
    # Randomization: std of the joint-angle noise (radians) around the rest pose.
    joint_noise: float = 0.35
    # Depth beyond this (metres) is invalid; the paper's range is 0.001-20 m.
    max_depth: float = 20.0
    # Sensor realism: also store a raw depth with stereo failures.
    raw_depth: bool = True
    # Resumability: episodes per shard (a killed render loses at most the shard it was writing).
    shard_size: int = 16
    seed: int = 0

    PRESETS: ClassVar[dict] = {
        # The paper's data are 580,960 real RealSense D405 frames (Table "Geometry post-training
        # configuration"); here the "paper" preset renders a large simulated set at 518-ready size.
        "paper": {"episodes": 2000, "frames_per_episode": 16, "width": 640, "height": 480},
        # CPU: a few hundred small frames, minutes to render.
        "cpu": {"source": "mixed", "episodes": 60, "frames_per_episode": 6, "width": 160, "height": 160},
        # Issue #21's in-domain set: 27,600 frames at 160x160 (frame_count()): 650 ManiSkill episodes
        # (10,400 frames), 1,950 MuJoCo library episodes (15,600) and 200 held-out-object episodes
        # (1,600, the test_objects split); about 10 GB on disk.
        "large": {"source": "mixed", "maniskill_fraction": 0.25, "objects": "library", "episodes": 2600,
                  "held_out_objects": 200, "frames_per_episode": 8, "width": 160, "height": 160, "shard_size": 16},
    }  # fmt: skip

    def __post_init__(self):
        check(self.source in SOURCES, "source", self.source, f"one of {SOURCES}")
        check(len(self.tasks) > 0, "tasks", self.tasks, "at least one task id")
        check(0 <= self.maniskill_fraction <= 1, "maniskill_fraction", self.maniskill_fraction, "a fraction in [0, 1]")
        check(self.objects in OBJECTS, "objects", self.objects, f"one of {OBJECTS}")
        check(self.held_out_objects >= 0, "held_out_objects", self.held_out_objects, "a non-negative number of episodes")
        check(self.held_out_objects == 0 or (self.objects == "library" and self.source != "maniskill"), "held_out_objects",
              self.held_out_objects, "0 unless objects='library' with MuJoCo scenes (the fixed scene's glass bottle "
              "is an evaluation prop)")
        check(self.episodes >= 1, "episodes", self.episodes, "at least 1")
        check(self.frames_per_episode >= 1, "frames_per_episode", self.frames_per_episode, "at least 1")
        check(self.width >= 16 and self.height >= 16, "width/height", (self.width, self.height), "at least 16 pixels")
        check(self.joint_noise >= 0, "joint_noise", self.joint_noise, "a non-negative angle")
        check(self.max_depth > 0, "max_depth", self.max_depth, "a positive number of metres")
        check(self.shard_size >= 1, "shard_size", self.shard_size, "at least 1 episode")

    def maniskill_episodes(self) -> int:
        """How many of the ``episodes`` are ManiSkill ones."""
        if self.source == "mixed":
            return math.ceil(self.episodes * self.maniskill_fraction)
        return self.episodes if self.source == "maniskill" else 0

    def frame_count(self) -> int:
        """The frames the render writes (ManiSkill frames come ``MANISKILL_VIEWS`` per step)."""
        ms = self.maniskill_episodes()
        return self.frames_per_episode * (MANISKILL_VIEWS * ms + (self.episodes - ms) + self.held_out_objects)


@dataclass(frozen=True)
class PlannedEpisode:
    """One episode of a render: its index, simulator, ManiSkill task, and whether it shows held-out objects."""

    index: int
    source: str  # "maniskill" or "mujoco"
    task: str = ""  # ManiSkill task id
    held_out: bool = False


def plan_episodes(config: RenderConfig) -> list[PlannedEpisode]:
    """The episodes of ``config`` in render order: ManiSkill, MuJoCo, then the held-out ones."""
    ms = config.maniskill_episodes()
    plan = [PlannedEpisode(e, "maniskill", config.tasks[e % len(config.tasks)]) for e in range(ms)]
    plan += [PlannedEpisode(e, "mujoco") for e in range(ms, config.episodes)]
    plan += [PlannedEpisode(config.episodes + i, "mujoco", held_out=True) for i in range(config.held_out_objects)]
    return plan


def render_dataset(config: RenderConfig, out: str | os.PathLike) -> RGBDDataset:
    """Renders ``config`` into the dataset directory ``out`` and opens it.

    Resumes a killed render of the same ``config`` (see the module docstring); when ``out`` is
    already a finished render of ``config`` it is opened as it is.
    """
    out = Path(out)
    if (out / "meta.json").is_file():
        done = RGBDDataset(out)
        if done.meta.get("render_config") == config.to_dict():
            log.info("%s is already rendered with this config: nothing to do", out)
            return done
    plan = plan_episodes(config)
    shards = [plan[i : i + config.shard_size] for i in range(0, len(plan), config.shard_size)]
    with ShardedRGBDWriter(out, source=config.source, signature=config.to_dict()) as writer, _Renderers(config) as renderers:
        todo = [k for k in range(len(shards)) if not writer.has_shard(k)]
        done_episodes = len(plan) - sum(len(shards[k]) for k in todo)
        bar = progress(total=len(plan), initial=done_episodes, desc="render episodes")
        try:
            for k in todo:
                frames, infos = FrameBuffer(), []
                for episode in shards[k]:
                    infos.append(renderers.render(episode, frames))
                    bar.update(1)
                writer.write_shard(k, frames, infos)
                log.info("render: shard %d/%d written (%d frames)", k + 1, len(shards), len(frames))
        finally:
            bar.close()
        return writer.finish(len(shards), held_out=[e.index for e in plan if e.held_out], seed=42,
                             extra_meta={"render_config": config.to_dict()})


class _Renderers:
    """The simulators of a render, made on first use and closed together."""

    def __init__(self, cfg: RenderConfig):
        self.cfg = cfg
        self.maniskill_envs: dict[str, Any] = {}
        self.fixed: _FixedScene | None = None
        self.base_spec = None  # the ALOHA arms and table, for library scenes

    def __enter__(self) -> _Renderers:
        from geoalign_rl.rendering import configure_rendering

        configure_rendering()  # before the simulators load their render backends
        return self

    def __exit__(self, *exc) -> None:
        for env in self.maniskill_envs.values():
            env.close()
        if self.fixed is not None:
            self.fixed.renderer.close()

    def render(self, episode: PlannedEpisode, frames: FrameBuffer) -> dict[str, Any]:
        """Adds ``episode``'s frames to ``frames``; returns what the episode shows (meta's episode_info)."""
        rng = np.random.default_rng([self.cfg.seed, episode.index])
        if episode.source == "maniskill":
            return self._maniskill(episode, frames, rng)
        if self.cfg.objects == "fixed":
            return self._fixed(episode, frames, rng)
        return self._library(episode, frames, rng)

    def _add(self, frames: FrameBuffer, rgb, depth, K, episode: int, camera: str, rng, classes: np.ndarray,
             segmentation: np.ndarray | None = None) -> None:
        cfg = self.cfg
        depth = np.where((depth > 0) & (depth <= cfg.max_depth), depth, 0.0).astype(np.float32)
        transparent = classes == PIXEL_CLASSES.index("transparent")
        raw = simulate_raw_depth(depth, transparent, segmentation, RawDepthConfig(), rng) if cfg.raw_depth else None
        frames.add(rgb, depth, K, episode=episode, camera=camera, raw_depth=raw, classes=classes)

    # -- ManiSkill -------------------------------------------------------------------------------
    def _maniskill(self, episode: PlannedEpisode, frames: FrameBuffer, rng: np.random.Generator) -> dict[str, Any]:
        import torch

        cfg, task = self.cfg, episode.task
        if task not in self.maniskill_envs:
            import gymnasium as gym
            import mani_skill.envs  # noqa: F401  (registers the tasks)

            from geoalign_rl.rendering import maniskill_backends

            sim_backend, render_backend = maniskill_backends("auto")
            self.maniskill_envs[task] = gym.make(task, obs_mode="rgb+depth", robot_uids="panda_wristcam", sim_backend=sim_backend,
                                                 render_backend=render_backend, sensor_configs=dict(width=cfg.width, height=cfg.height))
        env = self.maniskill_envs[task]
        env.reset(seed=int(rng.integers(2**31)))
        robot = env.unwrapped.agent.robot
        rest = robot.get_qpos().clone()
        limits = robot.get_qlimits()[0]  # [dof, 2]
        unlabelled = np.full((cfg.height, cfg.width), UNLABELLED, np.uint8)
        for _ in range(cfg.frames_per_episode):
            noise = torch.from_numpy(rng.normal(0.0, cfg.joint_noise, rest.shape[-1])).to(rest)
            q = torch.maximum(torch.minimum(rest[0] + noise, limits[:, 1]), limits[:, 0])
            robot.set_qpos(q[None])
            obs = env.unwrapped.get_obs()
            for cam, data in obs["sensor_data"].items():
                rgb = data["rgb"][0].cpu().numpy()
                depth = data["depth"][0, ..., 0].cpu().numpy().astype(np.float32) / 1000.0
                K = obs["sensor_param"][cam]["intrinsic_cv"][0].cpu().numpy()
                self._add(frames, rgb, depth, K, episode.index, f"{task}/{cam}", rng, unlabelled)
        return {"source": "maniskill", "task": task}

    # -- MuJoCo: the fixed scene -----------------------------------------------------------------
    def _fixed(self, episode: PlannedEpisode, frames: FrameBuffer, rng: np.random.Generator) -> dict[str, Any]:
        import mujoco

        cfg = self.cfg
        if self.fixed is None:
            self.fixed = _FixedScene.build(cfg.height, cfg.width)
        fixed = self.fixed
        model, data = fixed.model, fixed.data
        arm_joints = [j for j in range(model.njnt) if model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
        box_adr = model.jnt_qposadr[model.joint("red_box_joint").id]
        bottle, rod = model.body("glass_bottle").id, model.body("thin_rod").id
        mujoco.mj_resetDataKeyframe(model, data, 0)
        rest = data.qpos.copy()
        model.body_pos[bottle, :2] = rng.uniform([-0.25, 0.35], [0.25, 0.7])
        model.body_pos[rod, :2] = rng.uniform([-0.25, 0.35], [0.25, 0.7])
        model.body_quat[rod] = [np.cos(a := rng.uniform(0, np.pi)), 0, 0, np.sin(a)]
        model.cam_pos[:] = fixed.cam_pos0 + rng.normal(0, 0.03, fixed.cam_pos0.shape)
        for _ in range(cfg.frames_per_episode):
            for j in arm_joints:
                adr, (lo, hi) = model.jnt_qposadr[j], model.jnt_range[j]
                data.qpos[adr] = np.clip(rest[adr] + rng.normal(0, min(cfg.joint_noise, 0.5 * (hi - lo))), lo, hi)
            data.qpos[box_adr : box_adr + 3] = [*rng.uniform([-0.25, 0.35], [0.25, 0.7]), 0.02]
            mujoco.mj_forward(model, data)
            cam = _ALOHA_CAMERAS[int(rng.integers(len(_ALOHA_CAMERAS)))]
            rgb, depth, geom_id = _render_passes(fixed.renderer, data, cam)
            K = _intrinsic_from_fovy(float(model.cam_fovy[model.camera(cam).id]), cfg.width, cfg.height)
            classes, body_seg = _segment(model, geom_id, fixed.geom_class)
            self._add(frames, rgb, depth, K, episode.index, f"aloha/{cam}", rng, classes, body_seg)
        return {"source": "mujoco", "scene": "fixed", "objects": [{"kind": k, "class": c} for k, c in _FIXED_OBJECTS.items()]}

    # -- MuJoCo: library and held-out scenes -----------------------------------------------------
    def _library(self, episode: PlannedEpisode, frames: FrameBuffer, rng: np.random.Generator) -> dict[str, Any]:
        import mujoco

        from geoalign_rl.envs.aloha import aloha_base_spec
        from geoalign_rl.rendering import mujoco_renderer

        cfg = self.cfg
        if self.base_spec is None:
            self.base_spec = aloha_base_spec("joint_pos")
        scene = sample_scene(rng, cfg.scene, held_out=episode.held_out)
        model, geom_class = build_scene_model(scene, self.base_spec)
        data = mujoco.MjData(model)
        jitter_cameras(model, rng, cfg.scene.camera_jitter)
        renderer = mujoco_renderer(model, cfg.height, cfg.width)
        try:
            for _ in range(cfg.frames_per_episode):
                sample_arm_pose(model, data, rng, cfg.joint_noise)
                mujoco.mj_forward(model, data)
                view = sample_view(model, rng, cfg.scene, scene)
                camera, fovy = _camera(model, view)
                rgb, depth, geom_id = _render_passes(renderer, data, camera)
                K = _intrinsic_from_fovy(fovy, cfg.width, cfg.height)
                classes, body_seg = _segment(model, geom_id, geom_class)
                self._add(frames, rgb, depth, K, episode.index, f"aloha/{view.name}", rng, classes, body_seg)
        finally:
            renderer.close()
        return _scene_info(scene, episode.held_out)


@dataclass
class _FixedScene:
    """The fixed ALOHA scene, built once per render and moved per episode."""

    model: Any
    data: Any
    renderer: Any
    geom_class: np.ndarray  # uint8 [ngeom]: index into PIXEL_CLASSES
    cam_pos0: np.ndarray  # the cameras' positions before jitter

    @classmethod
    def build(cls, height: int, width: int) -> _FixedScene:
        import mujoco

        from geoalign_rl.rendering import mujoco_renderer

        model = _build_aloha_scene()
        geom_class = np.array([PIXEL_CLASSES.index(_FIXED_OBJECTS.get(model.body(int(b)).name, "scene"))
                               for b in model.geom_bodyid], np.uint8)  # fmt: skip
        return cls(model, mujoco.MjData(model), mujoco_renderer(model, height, width), geom_class, model.cam_pos.copy())


def _scene_info(scene: Scene, held_out: bool) -> dict[str, Any]:
    return {"source": "mujoco", "scene": scene.layout, "held_out": held_out,
            "objects": [{"kind": o.kind, "class": o.object_class} for o in scene.objects]}


# -- MuJoCo helpers ----------------------------------------------------------------------------

_ALOHA_CAMERAS = ("top", "angle", "front_close", "left_pillar", "right_pillar", "left_wrist", "right_wrist")
# The fixed scene's objects: body name -> pixel class (the red cube is the transfer-cube MJCF's "box").
_FIXED_OBJECTS = {"glass_bottle": "transparent", "thin_rod": "thin", "box": "opaque"}


def _aloha_xml() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("gym_aloha")
    if spec is None or spec.origin is None:
        raise RuntimeError("source='mujoco' renders the ALOHA scene of gym-aloha: install it with `pip install -e .[aloha]`")
    return Path(spec.origin).parent / "assets" / "bimanual_viperx_transfer_cube.xml"


def _build_aloha_scene():
    """ALOHA transfer-cube MJCF plus a glass bottle and a thin rod (static bodies, moved per episode)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(_aloha_xml()))
    bottle = spec.worldbody.add_body(name="glass_bottle", pos=[0.0, 0.5, 0.0])
    for i in range(16):
        a = 2 * np.pi * i / 16
        bottle.add_geom(
            name=f"glass_wall{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.011, 0.002, 0.07],
            pos=[0.04 * np.cos(a), 0.04 * np.sin(a), 0.07], euler=[0, 0, a + np.pi / 2],
            rgba=[0.85, 0.95, 1.0, 0.25], contype=0, conaffinity=0,
        )  # fmt: skip
    bottle.add_geom(name="glass_base", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.042, 0.003, 0], pos=[0, 0, 0.003],
                    rgba=[0.85, 0.95, 1.0, 0.25], contype=0, conaffinity=0)  # fmt: skip
    rod = spec.worldbody.add_body(name="thin_rod", pos=[0.1, 0.4, 0.004])
    rod.add_geom(name="thin_rod_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.004, 0.12, 0], euler=[0, np.pi / 2, 0],
                 rgba=[0.2, 0.2, 0.25, 1.0], contype=0, conaffinity=0)  # fmt: skip
    model = spec.compile()
    model.vis.quality.offsamples = 0  # no MSAA: the dominant cost under llvmpipe
    model.light_castshadow[:] = 0
    return model


def _intrinsic_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)  # MuJoCo's fovy is vertical, pixels square
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], np.float32)


def _camera(model, view):
    """``(camera for Renderer.update_scene, vertical fovy in degrees)`` of a :class:`View`."""
    import mujoco

    if view.name != FREE_CAMERA:
        return view.name, float(model.cam_fovy[model.camera(view.name).id])
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = view.lookat
    cam.distance, cam.azimuth, cam.elevation = view.distance, view.azimuth, view.elevation
    model.vis.global_.fovy = view.fovy  # the free camera's field of view
    return cam, view.fovy


def _render_passes(renderer, data, camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB ``[H, W, 3]``, depth ``[H, W]`` (metres) and the geom id of each pixel (-1: none) from ``camera``."""
    import mujoco

    renderer.update_scene(data, camera=camera)
    rgb = renderer.render().copy()
    renderer.enable_depth_rendering()
    renderer.update_scene(data, camera=camera)
    depth = renderer.render().copy()
    renderer.disable_depth_rendering()
    renderer.enable_segmentation_rendering()
    renderer.update_scene(data, camera=camera)
    seg = renderer.render()
    renderer.disable_segmentation_rendering()
    geom_id = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    return rgb, depth, geom_id


def _segment(model, geom_id: np.ndarray, geom_class: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: the class (uint8, ``scene`` where no geom) and the body id + 1 (0 where no geom)."""
    hit = geom_id >= 0
    safe = np.maximum(geom_id, 0)
    classes = np.where(hit, geom_class[safe], 0).astype(np.uint8)
    body_seg = np.where(hit, model.geom_bodyid[safe] + 1, 0)
    return classes, body_seg
