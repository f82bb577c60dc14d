"""Randomized ALOHA scenes for RGB-D rendering: object layouts, lights, table, cameras and arm poses.

A :class:`Scene` is everything that is fixed for one episode, drawn from a numpy ``Generator`` by
:func:`sample_scene`:

* **objects**: ``min_objects`` to ``max_objects`` library objects (:mod:`.object_library`) of kinds
  drawn uniformly, placed on the table in ``region`` with random yaws, footprints apart, or (for
  the held-out split) one evaluation task's props in its layout;
* **lights**: the ALOHA scene's three directional lights with random diffuse intensities and
  directions, up to ``max_extra_lights`` more (directional or spot, random position, direction and
  colour), and a random headlight;
* **table and floor**: a random table colour and, with probability ``floor_prob``, a floor plane
  under the table with a random builtin texture (otherwise the view beyond the table is sky, whose
  depth is invalid).

:func:`build_scene_model` compiles a scene on gym-aloha's ALOHA (the arms, table and cameras of
:func:`geoalign_rl.envs.aloha.aloha_base_spec`, objects static) and returns the model with the
pixel class of every geom. Per frame, :func:`sample_arm_pose` sets random joint angles (the start
pose plus Gaussian noise, clipped to the joint ranges, random finger openings) and
:func:`sample_view` picks a camera: one of the scene's cameras (their positions jittered once per
episode by :func:`jitter_cameras`) or, with probability ``lookat_prob``, a free camera looking at
one of the objects (moved a little) from a random distance, azimuth and elevation with a random
field of view.

Example:
    >>> import numpy as np
    >>> scene = sample_scene(np.random.default_rng(0), SceneConfig(), held_out=False)
    >>> 4 <= len(scene.objects) <= 10 and 3 <= len(scene.lights) <= 5
    True
    >>> sample_scene(np.random.default_rng(0), SceneConfig(), held_out=True).layout in HELD_OUT_LAYOUTS
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.geometry.dataset import PIXEL_CLASSES
from geoalign_rl.geometry.object_library import (
    HELD_OUT_LAYOUTS,
    LIBRARY,
    Look,
    SceneObject,
    sample_held_out_layout,
    sample_library_object,
    yaw_quat,
)

__all__ = ["SceneConfig", "Light", "Scene", "View", "HELD_OUT_LAYOUTS", "sample_scene", "build_scene_model",
           "jitter_cameras", "sample_view", "sample_arm_pose", "FREE_CAMERA"]

FREE_CAMERA = "free"  # the camera name of random look-at views
FLOOR_Z = -0.75  # the floor under the table top (m)


@dataclass
class SceneConfig(PresetConfig):
    """How :func:`sample_scene` and the per-frame samplers randomize an ALOHA scene."""

    # Objects of a library episode: how many, and where on the table (x_min, x_max, y_min, y_max; m).
    min_objects: int = 4
    max_objects: int = 10
    region: tuple[float, float, float, float] = (-0.3, 0.3, 0.3, 0.8)
    # Lights: extra lights beyond the scene's three, and the diffuse intensity range of each light.
    max_extra_lights: int = 2
    light_diffuse: tuple[float, float] = (0.05, 0.6)
    # Table colour and floor: the probability of a textured floor under the table.
    floor_prob: float = 0.5
    # Cameras: the per-episode position jitter of the scene's cameras (std, m) and the fraction of
    # frames seen from a random look-at view (at an object, moved by N(0, lookat_jitter) m), with its
    # distance (m), elevation and vertical field of view (degrees).
    camera_jitter: float = 0.03
    lookat_prob: float = 0.5
    lookat_jitter: float = 0.05
    lookat_distance: tuple[float, float] = (0.25, 0.9)
    lookat_elevation: tuple[float, float] = (-80.0, -20.0)
    lookat_fovy: tuple[float, float] = (40.0, 75.0)

    PRESETS: ClassVar[dict] = {
        # The paper renders nothing (its frames are real); both presets are this module's defaults.
        "paper": {},
        "cpu": {},
    }

    def __post_init__(self):
        check(1 <= self.min_objects <= self.max_objects, "min_objects/max_objects", (self.min_objects, self.max_objects), "1 <= min <= max")
        x0, x1, y0, y1 = self.region
        check(x0 < x1 and y0 < y1, "region", self.region, "(x_min, x_max, y_min, y_max) with min < max")
        check(self.max_extra_lights >= 0, "max_extra_lights", self.max_extra_lights, "a non-negative count")
        check(0 <= self.light_diffuse[0] <= self.light_diffuse[1], "light_diffuse", self.light_diffuse, "0 <= low <= high")
        check(0 <= self.floor_prob <= 1, "floor_prob", self.floor_prob, "a probability in [0, 1]")
        check(self.camera_jitter >= 0, "camera_jitter", self.camera_jitter, "a non-negative std in metres")
        check(0 <= self.lookat_prob <= 1, "lookat_prob", self.lookat_prob, "a probability in [0, 1]")
        check(self.lookat_jitter >= 0, "lookat_jitter", self.lookat_jitter, "a non-negative std in metres")
        check(0 < self.lookat_distance[0] <= self.lookat_distance[1], "lookat_distance", self.lookat_distance, "0 < low <= high metres")
        check(-90 <= self.lookat_elevation[0] <= self.lookat_elevation[1] < 0, "lookat_elevation", self.lookat_elevation,
              "-90 <= low <= high < 0 degrees (looking down)")
        check(0 < self.lookat_fovy[0] <= self.lookat_fovy[1] < 180, "lookat_fovy", self.lookat_fovy, "0 < low <= high < 180 degrees")


@dataclass(frozen=True)
class Light:
    """A light of the scene (MuJoCo conventions)."""

    pos: tuple[float, float, float]
    dir: tuple[float, float, float]
    diffuse: tuple[float, float, float]
    directional: bool = True


@dataclass(frozen=True)
class Scene:
    """What stays fixed during one episode (see the module docstring)."""

    objects: tuple[SceneObject, ...]
    lights: tuple[Light, ...]  # the first three replace the ALOHA scene's lights
    headlight: tuple[float, float]  # ambient, diffuse
    table_rgba: tuple[float, float, float, float]
    floor: Look | None  # None: no floor (sky)
    layout: str  # "library" or the held-out task layout (a key of HELD_OUT_LAYOUTS)


@dataclass(frozen=True)
class View:
    """The camera of one frame: a model camera name or the free camera (look-at parameters)."""

    name: str  # a model camera or FREE_CAMERA
    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 0.0
    azimuth: float = 0.0
    elevation: float = 0.0
    fovy: float = 45.0


def _unit(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(x) for x in v / np.linalg.norm(v))


def _light(rng: np.random.Generator, cfg: SceneConfig, directional: bool) -> Light:
    pos = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(0.5, 1.5)]) + [0.0, 0.5, 0.0]
    target = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0]) + [0.0, 0.5, 0.0]
    tint = rng.uniform(0.85, 1.0, 3)
    return Light(tuple(float(x) for x in pos), _unit(target - pos), tuple(float(x) for x in tint * rng.uniform(*cfg.light_diffuse)), directional)


def _layout(rng: np.random.Generator, cfg: SceneConfig) -> list[SceneObject]:
    """Library objects of random kinds, placed in ``region`` without overlapping footprints (as far as tries allow)."""
    kinds = list(LIBRARY)
    x0, x1, y0, y1 = cfg.region
    placed: list[SceneObject] = []
    for _ in range(int(rng.integers(cfg.min_objects, cfg.max_objects + 1))):
        obj = sample_library_object(kinds[int(rng.integers(len(kinds)))], rng)
        for _ in range(20):
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if all(math.hypot(x - o.pos[0], y - o.pos[1]) >= obj.radius + o.radius for o in placed):
                break
        placed.append(obj.placed(x, y, rng.uniform(-math.pi, math.pi)))
    return placed


def sample_scene(rng: np.random.Generator, cfg: SceneConfig, held_out: bool) -> Scene:
    """One episode's scene: library objects, or (``held_out``) an evaluation task's props."""
    if held_out:
        layout, objects = sample_held_out_layout(rng)
    else:
        layout, objects = "library", _layout(rng, cfg)
    lights = [_light(rng, cfg, directional=True) for _ in range(3)]
    lights += [_light(rng, cfg, directional=bool(rng.random() < 0.5)) for _ in range(int(rng.integers(cfg.max_extra_lights + 1)))]
    headlight = (float(rng.uniform(0.05, 0.4)), float(rng.uniform(0.05, 0.5)))
    table = (*(float(v) for v in rng.uniform(0.1, 0.9) * rng.uniform(0.7, 1.0, 3)), 1.0)
    floor = None
    if rng.random() < cfg.floor_prob:
        floor = Look(rgba=(1.0, 1.0, 1.0, 1.0), texture=str(rng.choice(["checker", "gradient", "flat"])),
                     rgb1=tuple(float(v) for v in rng.uniform(0, 1, 3)), rgb2=tuple(float(v) for v in rng.uniform(0, 1, 3)))
    return Scene(tuple(objects), tuple(lights), headlight, table, floor, layout)


# -- the MuJoCo model ----------------------------------------------------------------------------


def _material(spec, name: str, look: Look, texture_type) -> str:
    """Adds ``look`` as material ``name`` (and its texture) to ``spec``; returns the material name."""
    import mujoco

    rgba = look.rgba if look.texture == "none" else (1.0, 1.0, 1.0, look.rgba[3])  # the texture gives the colour
    mat = spec.add_material(name=name, rgba=list(rgba), specular=look.specular, shininess=look.shininess,
                            reflectance=look.reflectance)
    if look.texture != "none":
        builtin = {"flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT, "checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                   "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT}[look.texture]  # fmt: skip
        spec.add_texture(name=f"{name}_tex", type=texture_type, builtin=builtin, rgb1=list(look.rgb1), rgb2=list(look.rgb2),
                         width=64, height=64)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_tex"
        if texture_type == mujoco.mjtTexture.mjTEXTURE_2D:
            mat.texrepeat = [8, 8]
    return name


def build_scene_model(scene: Scene, base_spec=None):
    """Compiles ``scene`` on the ALOHA arms and table: ``(mujoco.MjModel, geom_class uint8 [ngeom])``.

    ``geom_class`` holds the index into :data:`~geoalign_rl.geometry.dataset.PIXEL_CLASSES` of every
    geom (``scene`` for the robot, table and floor). ``base_spec`` (an ``MjSpec`` of
    :func:`~geoalign_rl.envs.aloha.aloha_base_spec`) is copied, not changed; ``None`` loads one.
    Rendering settings are the fast offscreen ones: no MSAA, no shadows.
    """
    import mujoco

    from geoalign_rl.envs.aloha import aloha_base_spec

    spec = (base_spec if base_spec is not None else aloha_base_spec("joint_pos")).copy()
    shapes = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
              "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID}  # fmt: skip
    existing = list(spec.lights)  # the ALOHA scene's three, changed; then new ones
    for i, light in enumerate(scene.lights):
        light_type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL if light.directional else mujoco.mjtLightType.mjLIGHT_SPOT
        target = existing[i] if i < len(existing) else spec.worldbody.add_light()
        target.pos, target.dir, target.diffuse, target.type = list(light.pos), list(light.dir), list(light.diffuse), light_type
        target.castshadow = False
    spec.visual.headlight.ambient = [scene.headlight[0]] * 3
    spec.visual.headlight.diffuse = [scene.headlight[1]] * 3
    spec.geom("table").rgba = list(scene.table_rgba)
    if scene.floor is not None:
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0.5, FLOOR_Z],
                                material=_material(spec, "floor_mat", scene.floor, mujoco.mjtTexture.mjTEXTURE_2D),
                                contype=0, conaffinity=0)  # fmt: skip
    classes: dict[str, int] = {}
    for i, obj in enumerate(scene.objects):
        name = f"obj{i:02d}"
        classes[name] = PIXEL_CLASSES.index(obj.object_class)
        if obj.mjcf is not None:  # a held-out prop: the task's own MJCF body
            child = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{obj.mjcf(name)}</worldbody></mujoco>")
            frame = spec.worldbody.add_frame(pos=list(obj.pos), quat=list(yaw_quat(obj.yaw)))
            frame.attach_body(child.worldbody.first_body(), "", "")
            continue
        body = spec.worldbody.add_body(name=name, pos=list(obj.pos), quat=list(yaw_quat(obj.yaw)))
        material = _material(spec, f"{name}_mat", obj.look, mujoco.mjtTexture.mjTEXTURE_CUBE)
        for j, part in enumerate(obj.parts):
            body.add_geom(name=f"{name}/{j:02d}", type=shapes[part.shape], size=list(part.size), pos=list(part.pos),
                          quat=list(part.quat), material=material, contype=0, conaffinity=0)  # fmt: skip
    model = spec.compile()
    model.vis.quality.offsamples = 0  # no MSAA: the dominant cost under llvmpipe
    model.light_castshadow[:] = 0
    geom_class = np.zeros(model.ngeom, np.uint8)
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        while body and int(model.body_parentid[body]) != 0:  # the object's top body
            body = int(model.body_parentid[body])
        geom_class[g] = classes.get(model.body(body).name, 0)
    return model, geom_class


# -- per episode and per frame -------------------------------------------------------------------


def jitter_cameras(model, rng: np.random.Generator, std: float) -> None:
    """Moves every model camera by Gaussian noise of ``std`` metres (targeting cameras keep their target)."""
    model.cam_pos[:] = model.cam_pos + rng.normal(0.0, std, model.cam_pos.shape)


def sample_view(model, rng: np.random.Generator, cfg: SceneConfig, scene: Scene) -> View:
    """A model camera (uniformly), or with probability ``lookat_prob`` a random look-at view of one
    of the scene's objects (of the work area's centre when there are none)."""
    if rng.random() >= cfg.lookat_prob:
        return View(model.camera(int(rng.integers(model.ncam))).name)
    target = scene.objects[int(rng.integers(len(scene.objects)))].pos if scene.objects else (0.0, 0.5, 0.0)
    lookat = tuple(float(v) for v in np.asarray(target) + rng.normal(0.0, cfg.lookat_jitter, 3) * [1, 1, 0.5])
    return View(FREE_CAMERA, lookat, float(rng.uniform(*cfg.lookat_distance)), float(rng.uniform(0.0, 360.0)),
                float(rng.uniform(*cfg.lookat_elevation)), float(rng.uniform(*cfg.lookat_fovy)))


def sample_arm_pose(model, data, rng: np.random.Generator, joint_noise: float) -> None:
    """Sets ``data.qpos``: the ALOHA start pose plus N(0, ``joint_noise``) per arm joint (clipped to its
    range, the noise at most half the range), and a uniform opening of each gripper."""
    import mujoco

    from geoalign_rl.envs.aloha import START_ARM_POSE

    if model.nq != len(START_ARM_POSE):
        raise ValueError(f"model with nq={model.nq} is invalid: expected the ALOHA arms' {len(START_ARM_POSE)} joints only (static objects)")
    for j in range(model.njnt):
        if model.jnt_type[j] not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            continue
        adr, (lo, hi) = int(model.jnt_qposadr[j]), model.jnt_range[j]
        if model.joint(j).name.endswith("_finger"):
            data.qpos[adr] = rng.uniform(lo, hi)
        else:
            data.qpos[adr] = np.clip(START_ARM_POSE[adr] + rng.normal(0.0, min(joint_noise, 0.5 * (hi - lo))), lo, hi)
