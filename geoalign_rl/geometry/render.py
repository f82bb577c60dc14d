"""Rendering robot-domain RGB-D datasets from this project's simulated cameras (ManiSkill, MuJoCo).

The paper post-trains on real RGB-D frames of robot workspaces; here the same pipeline runs on frames
rendered on the CPU with randomized robot and object poses:

* ``maniskill``: ManiSkill 3 tabletop tasks (``PickCube-v1``, ``StackCube-v1``, ...) with the
  ``panda_wristcam`` robot, so every frame pair has the task's fixed ``base_camera`` and the moving
  ``hand_camera``. Each episode is a ``reset(seed)`` (the task's own object randomization); each frame
  sets a random arm configuration (rest pose plus Gaussian noise, clipped to the joint limits) and
  renders. Depth comes as int16 millimetres (0 = no hit), converted to metres.
* ``mujoco``: the ALOHA bimanual ViperX scene (``gym-aloha``'s MJCF, the ``aloha`` extra) with an added
  glass bottle (16 thin transparent walls) and a thin rod, randomized joint angles, cube, bottle and
  rod positions and jittered camera positions, rendered with MuJoCo's fast offscreen settings (no MSAA,
  no shadows). Depth beyond ``max_depth`` (the sky) is invalid. The segmentation gives transparent and
  thin-object masks for the sensor-realism raw depth.

With ``raw_depth=True`` each frame also stores :func:`~geoalign_rl.geometry.raw_depth.simulate_raw_depth`
of its ground truth (glass holes, thin-object and edge dropout, noise).

Example (``cpu`` preset sizes; see ``geoalign geometry render --help``):
    >>> cfg = RenderConfig.from_preset("cpu", source="mujoco", episodes=4)
    >>> cfg.frames_per_episode, cfg.height
    (6, 160)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.geometry.dataset import RGBDDataset, RGBDWriter
from geoalign_rl.geometry.raw_depth import RawDepthConfig, simulate_raw_depth
from geoalign_rl.progress import get_logger, progress

__all__ = ["RenderConfig", "render_dataset", "SOURCES"]

SOURCES = ("maniskill", "mujoco", "mixed")
log = get_logger(__name__)


@dataclass
class RenderConfig(PresetConfig):
    """What :func:`render_dataset` renders."""

    # Scenes: "maniskill", "mujoco" or "mixed" (half the episodes each) and, for ManiSkill, the
    # task ids cycled over episodes.
    source: str = "maniskill"
    tasks: tuple[str, ...] = ("PickCube-v1", "StackCube-v1", "PushCube-v1", "PegInsertionSide-v1", "LiftPegUpright-v1")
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
    seed: int = 0

    PRESETS: ClassVar[dict] = {
        # The paper's data are 580,960 real RealSense D405 frames (Table "Geometry post-training
        # configuration"); here the "paper" preset renders a large simulated set at 518-ready size.
        "paper": {"episodes": 2000, "frames_per_episode": 16, "width": 640, "height": 480},
        # CPU: a few hundred small frames, minutes to render.
        "cpu": {"source": "mixed", "episodes": 60, "frames_per_episode": 6, "width": 160, "height": 160},
    }

    def __post_init__(self):
        check(self.source in SOURCES, "source", self.source, f"one of {SOURCES}")
        check(len(self.tasks) > 0, "tasks", self.tasks, "at least one task id")
        check(self.episodes >= 1, "episodes", self.episodes, "at least 1")
        check(self.frames_per_episode >= 1, "frames_per_episode", self.frames_per_episode, "at least 1")
        check(self.width >= 16 and self.height >= 16, "width/height", (self.width, self.height), "at least 16 pixels")
        check(self.joint_noise >= 0, "joint_noise", self.joint_noise, "a non-negative angle")
        check(self.max_depth > 0, "max_depth", self.max_depth, "a positive number of metres")


def render_dataset(config: RenderConfig, out: str | os.PathLike) -> RGBDDataset:
    """Renders ``config`` into a new dataset directory ``out`` (written atomically) and opens it."""
    writer = RGBDWriter(out, source=config.source, extra_meta={"render_config": config.to_dict()})
    rng = np.random.default_rng(config.seed)
    if config.source == "mixed":
        n_ms = (config.episodes + 1) // 2
        _render_maniskill(config.replace(episodes=n_ms), writer, rng)
        if config.episodes > n_ms:
            _render_mujoco(config.replace(episodes=config.episodes - n_ms), writer, rng, first_episode=n_ms)
    elif config.source == "maniskill":
        _render_maniskill(config, writer, rng)
    else:
        _render_mujoco(config, writer, rng)
    return writer.close(seed=42)


def _add(writer: RGBDWriter, cfg: RenderConfig, rgb, depth, K, episode, camera, rng, transparent=None, segmentation=None):
    depth = np.where((depth > 0) & (depth <= cfg.max_depth), depth, 0.0).astype(np.float32)
    raw = simulate_raw_depth(depth, transparent, segmentation, RawDepthConfig(), rng) if cfg.raw_depth else None
    writer.add(rgb, depth, K, episode=episode, camera=camera, raw_depth=raw)


# -- ManiSkill ---------------------------------------------------------------------------------


def _render_maniskill(cfg: RenderConfig, writer: RGBDWriter, rng: np.random.Generator) -> None:
    from geoalign_rl.rendering import configure_rendering, maniskill_backends

    configure_rendering()
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the tasks)
    import torch

    sim_backend, render_backend = maniskill_backends("auto")
    envs: dict[str, object] = {}
    try:
        for ep in progress(range(cfg.episodes), desc="render maniskill", total=cfg.episodes):
            task = cfg.tasks[ep % len(cfg.tasks)]
            if task not in envs:
                envs[task] = gym.make(
                    task,
                    obs_mode="rgb+depth",
                    robot_uids="panda_wristcam",
                    sim_backend=sim_backend,
                    render_backend=render_backend,
                    sensor_configs=dict(width=cfg.width, height=cfg.height),
                )
            env = envs[task]
            env.reset(seed=int(rng.integers(2**31)))
            robot = env.unwrapped.agent.robot
            rest = robot.get_qpos().clone()
            limits = robot.get_qlimits()[0]  # [dof, 2]
            for _ in range(cfg.frames_per_episode):
                noise = torch.from_numpy(rng.normal(0.0, cfg.joint_noise, rest.shape[-1])).to(rest)
                q = torch.maximum(torch.minimum(rest[0] + noise, limits[:, 1]), limits[:, 0])
                robot.set_qpos(q[None])
                obs = env.unwrapped.get_obs()
                for cam, data in obs["sensor_data"].items():
                    rgb = data["rgb"][0].cpu().numpy()
                    depth = data["depth"][0, ..., 0].cpu().numpy().astype(np.float32) / 1000.0
                    K = obs["sensor_param"][cam]["intrinsic_cv"][0].cpu().numpy()
                    _add(writer, cfg, rgb, depth, K, ep, f"{task}/{cam}", rng)
            log.info("render maniskill: episode %d/%d (%s) done, %d frames rendered", ep + 1, cfg.episodes, task,
                     len(writer))
    finally:
        for env in envs.values():
            env.close()


# -- MuJoCo (ALOHA) ----------------------------------------------------------------------------

_ALOHA_CAMERAS = ("top", "angle", "front_close", "left_pillar", "right_pillar", "left_wrist", "right_wrist")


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


def _render_mujoco(cfg: RenderConfig, writer: RGBDWriter, rng: np.random.Generator, first_episode: int = 0) -> None:
    from geoalign_rl.rendering import configure_rendering

    configure_rendering()
    import mujoco

    model = _build_aloha_scene()
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, cfg.height, cfg.width)
    glass_ids = np.array([i for i in range(model.ngeom) if model.geom(i).name.startswith("glass_")])
    arm_joints = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE or model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE]
    box_adr = model.jnt_qposadr[model.joint("red_box_joint").id]
    bottle, rod = model.body("glass_bottle").id, model.body("thin_rod").id
    cam_pos0 = model.cam_pos.copy()
    try:
        for ep in progress(range(cfg.episodes), desc="render mujoco", total=cfg.episodes):
            mujoco.mj_resetDataKeyframe(model, data, 0)
            rest = data.qpos.copy()
            model.body_pos[bottle, :2] = rng.uniform([-0.25, 0.35], [0.25, 0.7])
            model.body_pos[rod, :2] = rng.uniform([-0.25, 0.35], [0.25, 0.7])
            model.body_quat[rod] = [np.cos(a := rng.uniform(0, np.pi)), 0, 0, np.sin(a)]
            model.cam_pos[:] = cam_pos0 + rng.normal(0, 0.03, cam_pos0.shape)
            for _ in range(cfg.frames_per_episode):
                for j in arm_joints:
                    adr, (lo, hi) = model.jnt_qposadr[j], model.jnt_range[j]
                    data.qpos[adr] = np.clip(rest[adr] + rng.normal(0, min(cfg.joint_noise, 0.5 * (hi - lo))), lo, hi)
                data.qpos[box_adr : box_adr + 3] = [*rng.uniform([-0.25, 0.35], [0.25, 0.7]), 0.02]
                mujoco.mj_forward(model, data)
                cam = _ALOHA_CAMERAS[int(rng.integers(len(_ALOHA_CAMERAS)))]
                renderer.update_scene(data, camera=cam)
                rgb = renderer.render().copy()
                renderer.enable_depth_rendering()
                renderer.update_scene(data, camera=cam)
                depth = renderer.render().copy()
                renderer.disable_depth_rendering()
                renderer.enable_segmentation_rendering()
                renderer.update_scene(data, camera=cam)
                seg = renderer.render()
                renderer.disable_segmentation_rendering()
                geom_id = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
                transparent = np.isin(geom_id, glass_ids)
                body_seg = np.where(geom_id >= 0, model.geom_bodyid[np.maximum(geom_id, 0)] + 1, 0)
                K = _intrinsic_from_fovy(float(model.cam_fovy[model.camera(cam).id]), cfg.width, cfg.height)
                _add(writer, cfg, rgb, depth, K, first_episode + ep, f"aloha/{cam}", rng, transparent=transparent, segmentation=body_seg)
            log.info("render mujoco: episode %d/%d done, %d frames rendered", ep + 1, cfg.episodes, len(writer))
    finally:
        renderer.close()
