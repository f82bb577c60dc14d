"""MJCF builders for the ALOHA geometry suite's props: bottle, ice cube, tape rolls, plate, covered box.

Every builder returns one ``<body>`` element as an MJCF string (a free body unless ``free=False``)
whose geoms are all convex primitives, so MuJoCo collides them exactly; hollow shapes (bottle, tape
rolls, plate rim, box walls) are rings of thin boxes around a circle. Names are prefixed with the
body name (``bottle/wall_03``), so a task finds a prop's geoms with :func:`geom_names`.

The looks matter as much as the shapes (the paper's props are picked for what RGB and depth sensors
get wrong): the bottle is glass (``rgba`` alpha 0.25, which renders as glass with the fast software
settings), the clear tape is a thin, pale, half-transparent ring that barely stands out from the
box floor, and the ice cube is translucent.

Dimensions live in frozen dataclasses (:class:`RingDims`, :class:`BottleDims`, ...) that the tasks
also read for their success conditions, so a shape and its success test never disagree.

Example:
    >>> import mujoco
    >>> xml = ring_body("small_ring", SMALL_TAPE_ROLL, rgba=(0.9, 0.6, 0.2, 1))
    >>> model = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{xml}</worldbody></mujoco>")
    >>> len(geom_names(model, "small_ring")), SMALL_TAPE_ROLL.outer_radius < BIG_TAPE_ROLL.inner_radius
    (16, True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "RingDims",
    "BottleDims",
    "PlateDims",
    "BoxDims",
    "SMALL_TAPE_ROLL",
    "BIG_TAPE_ROLL",
    "CLEAR_TAPE",
    "BOTTLE",
    "PLATE",
    "COVERED_BOX",
    "ICE_CUBE_HALF",
    "BLOCK_HALF",
    "GLASS_RGBA",
    "ICE_RGBA",
    "CLEAR_TAPE_RGBA",
    "GRASP_CONTACT",
    "STIFF_CONTACT",
    "ring_geoms",
    "ring_body",
    "bottle_body",
    "cube_body",
    "plate_body",
    "covered_box_body",
    "geom_names",
]

# Contact parameters of graspable props: gym-aloha's transfer-cube box (soft, high-friction contacts
# that let the ViperX fingers hold an object without slipping).
GRASP_CONTACT = 'condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"'
# Contact parameters of containers and supports (bottle, big tape roll, plate, box): stiff contacts
# that take precedence (``priority``) over the soft ones above, so that a falling cube cannot sink
# through a 1 cm bottle base (with MuJoCo's default 20 ms time constant it sinks about v * 20 ms).
STIFF_CONTACT = 'priority="1" solref="0.005 1"'


@dataclass(frozen=True)
class RingDims:
    """An annulus (tape roll) made of ``segments`` boxes: radii and height in metres."""

    inner_radius: float  # radius of the opening
    outer_radius: float  # radius of the outside surface
    height: float  # full height of the roll
    segments: int = 16  # boxes around the circle
    mass: float = 0.05  # kg

    @property
    def wall(self) -> float:
        """Radial thickness of the wall."""
        return self.outer_radius - self.inner_radius

    @property
    def mid_radius(self) -> float:
        """Radius of the wall's centre line (where a pinch grasp holds the roll)."""
        return 0.5 * (self.inner_radius + self.outer_radius)


@dataclass(frozen=True)
class BottleDims:
    """An open glass bottle: straight wall of ``segments`` boxes on a base disk, open mouth at the top."""

    inner_radius: float = 0.036  # radius of the inside (and of the mouth)
    wall: float = 0.004  # glass thickness
    height: float = 0.13  # base bottom to mouth
    base: float = 0.012  # thickness of the base disk (thick: a falling cube must not tunnel into it)
    segments: int = 16
    mass: float = 0.4  # kg: heavy enough to stand when the cube hits the rim


@dataclass(frozen=True)
class PlateDims:
    """A plate: a flat disk with an optional low rim of ``segments`` boxes."""

    radius: float = 0.085
    thickness: float = 0.008
    rim_height: float = 0.008  # 0 for a flat plate
    rim_width: float = 0.006
    segments: int = 20
    mass: float = 0.3


@dataclass(frozen=True)
class BoxDims:
    """An open-top box (floor and four walls) whose far half is covered by a plate resting on its walls."""

    half_x: float = 0.095  # half inside length along the box's x axis
    half_y: float = 0.07  # half inside width
    height: float = 0.035  # wall height above the floor
    wall: float = 0.005  # wall and floor thickness
    cover: float = 0.45  # fraction of the opening (along +x) the plate covers
    mass: float = 1.0

    @property
    def cover_edge(self) -> float:
        """x (box frame) of the covering plate's edge: the opening is uncovered for x below it."""
        return self.half_x - 2 * self.half_x * self.cover

    @property
    def top(self) -> float:
        """Height of the walls' top above the box's bottom."""
        return self.wall + self.height


SMALL_TAPE_ROLL = RingDims(inner_radius=0.016, outer_radius=0.028, height=0.025)
BIG_TAPE_ROLL = RingDims(inner_radius=0.042, outer_radius=0.058, height=0.03, segments=20, mass=0.4)
CLEAR_TAPE = RingDims(inner_radius=0.019, outer_radius=0.027, height=0.014, mass=0.03)
BOTTLE = BottleDims()
PLATE = PlateDims()
COVERED_BOX = BoxDims()
ICE_CUBE_HALF = 0.011  # half side of the ice cube
BLOCK_HALF = 0.02  # half side of the block placed relative to the plate

GLASS_RGBA = (0.85, 0.95, 1.0, 0.25)
ICE_RGBA = (0.8, 0.92, 1.0, 0.65)
CLEAR_TAPE_RGBA = (0.9, 0.9, 0.86, 0.45)


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _joint(name: str, free: bool) -> str:
    return f'<freejoint name="{name}/joint"/>' if free else ""


def ring_geoms(
    prefix: str,
    inner_radius: float,
    outer_radius: float,
    height: float,
    segments: int,
    *,
    z: float = 0.0,
    rgba: Sequence[float] = (1, 1, 1, 1),
    extra: str = "",
) -> str:
    """``segments`` box geoms forming an annulus centred on the body's z axis, bottom at ``z``.

    Adjacent boxes overlap slightly (tangential half-length ``r_out * tan(pi / n)``) so the ring
    has no gaps for a small object to slip through.
    """
    if not 0 < inner_radius < outer_radius:
        raise ValueError(f"ring radii ({inner_radius}, {outer_radius}) are invalid: expected 0 < inner < outer")
    if segments < 6:
        raise ValueError(f"segments={segments} is invalid: expected >= 6")
    r_mid = 0.5 * (inner_radius + outer_radius)
    half = (0.5 * (outer_radius - inner_radius), outer_radius * math.tan(math.pi / segments), 0.5 * height)
    geoms = []
    for i in range(segments):
        theta = 2 * math.pi * i / segments
        pos = (r_mid * math.cos(theta), r_mid * math.sin(theta), z + 0.5 * height)
        quat = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
        geoms.append(
            f'<geom name="{prefix}_{i:02d}" type="box" size="{_fmt(half)}" pos="{_fmt(pos)}" '
            f'quat="{_fmt(quat)}" rgba="{_fmt(rgba)}" {extra}/>'
        )
    return "\n".join(geoms)


def ring_body(
    name: str,
    dims: RingDims,
    *,
    rgba: Sequence[float],
    pos: Sequence[float] = (0, 0, 0),
    free: bool = True,
    contact: str = GRASP_CONTACT,
) -> str:
    """A tape roll: the annulus of ``dims``, bottom at the body origin (``contact``: its contact parameters)."""
    walls = ring_geoms(
        f"{name}/wall", dims.inner_radius, dims.outer_radius, dims.height, dims.segments, rgba=rgba,
        extra=contact,
    )
    inertia = dims.mass * dims.outer_radius**2 / 2
    return (
        f'<body name="{name}" pos="{_fmt(pos)}">{_joint(name, free)}'
        f'<inertial pos="0 0 {dims.height / 2:.6g}" mass="{dims.mass}" '
        f'diaginertia="{inertia:.6g} {inertia:.6g} {inertia:.6g}"/>\n{walls}\n</body>'
    )


def bottle_body(
    name: str = "bottle",
    dims: BottleDims = BOTTLE,
    *,
    rgba: Sequence[float] = GLASS_RGBA,
    pos: Sequence[float] = (0, 0, 0),
    free: bool = True,
) -> str:
    """The transparent bottle: a glass wall ring on a glass base disk, origin at the bottom centre."""
    outer = dims.inner_radius + dims.wall
    wall = ring_geoms(
        f"{name}/wall", dims.inner_radius, outer, dims.height - dims.base, dims.segments, z=dims.base, rgba=rgba,
        extra=STIFF_CONTACT,
    )
    base = (
        f'<geom name="{name}/base" type="cylinder" size="{outer:.6g} {dims.base / 2:.6g}" '
        f'pos="0 0 {dims.base / 2:.6g}" rgba="{_fmt(rgba)}" {STIFF_CONTACT}/>'
    )
    return (
        f'<body name="{name}" pos="{_fmt(pos)}">{_joint(name, free)}'
        f'<inertial pos="0 0 {dims.base:.6g}" mass="{dims.mass}" diaginertia="0.002 0.002 0.001"/>\n'
        f"{base}\n{wall}\n</body>"
    )


def cube_body(
    name: str,
    half: float,
    *,
    rgba: Sequence[float],
    pos: Sequence[float] = (0, 0, 0),
    mass: float = 0.02,
    free: bool = True,
) -> str:
    """A graspable cube of half side ``half``, origin at its centre."""
    inertia = mass * (2 * half) ** 2 / 6
    return (
        f'<body name="{name}" pos="{_fmt(pos)}">{_joint(name, free)}'
        f'<inertial pos="0 0 0" mass="{mass}" diaginertia="{inertia:.6g} {inertia:.6g} {inertia:.6g}"/>'
        f'<geom name="{name}/geom" type="box" size="{half:.6g} {half:.6g} {half:.6g}" rgba="{_fmt(rgba)}" '
        f"{GRASP_CONTACT}/></body>"
    )


def _plate_geoms(name: str, dims: PlateDims, rgba: Sequence[float], rim_rgba: Sequence[float], z: float) -> str:
    disk = (
        f'<geom name="{name}/disk" type="cylinder" size="{dims.radius:.6g} {dims.thickness / 2:.6g}" '
        f'pos="0 0 {z + dims.thickness / 2:.6g}" rgba="{_fmt(rgba)}" {STIFF_CONTACT}/>'
    )
    if dims.rim_height <= 0:
        return disk
    rim = ring_geoms(
        f"{name}/rim", dims.radius - dims.rim_width, dims.radius, dims.rim_height, dims.segments,
        z=z + dims.thickness, rgba=rim_rgba, extra=STIFF_CONTACT,
    )
    return f"{disk}\n{rim}"


def plate_body(
    name: str = "plate",
    dims: PlateDims = PLATE,
    *,
    rgba: Sequence[float] = (0.93, 0.93, 0.9, 1),
    rim_rgba: Sequence[float] = (0.75, 0.82, 0.92, 1),
    pos: Sequence[float] = (0, 0, 0),
    free: bool = True,
) -> str:
    """A plate: a flat disk (with a low coloured rim), origin at the bottom centre."""
    return (
        f'<body name="{name}" pos="{_fmt(pos)}">{_joint(name, free)}'
        f'<inertial pos="0 0 {dims.thickness / 2:.6g}" mass="{dims.mass}" diaginertia="0.0006 0.0006 0.001"/>\n'
        f"{_plate_geoms(name, dims, rgba, rim_rgba, 0.0)}\n</body>"
    )


def covered_box_body(
    name: str = "box",
    dims: BoxDims = COVERED_BOX,
    plate: PlateDims = PlateDims(radius=0.09, rim_height=0.0),
    *,
    rgba: Sequence[float] = (0.62, 0.45, 0.3, 1),
    plate_rgba: Sequence[float] = (0.93, 0.93, 0.9, 1),
    pos: Sequence[float] = (0, 0, 0),
    free: bool = True,
) -> str:
    """An open cardboard box whose +x part is covered by a plate lying on its walls; origin at the bottom.

    The plate is part of the box body (it never slides off), centred so that it covers the fraction
    ``dims.cover`` of the opening along +x; the uncovered part is where the tape can be reached.
    """
    hx, hy, h, t = dims.half_x, dims.half_y, dims.height, dims.wall
    geoms = [
        f'<geom name="{name}/floor" type="box" size="{hx + t:.6g} {hy + t:.6g} {t / 2:.6g}" pos="0 0 {t / 2:.6g}" '
        f'rgba="{_fmt(rgba)}" {STIFF_CONTACT}/>',
    ]
    for side, (px, py, sx, sy) in {
        "wall_px": (hx + t / 2, 0, t / 2, hy + t),
        "wall_nx": (-hx - t / 2, 0, t / 2, hy + t),
        "wall_py": (0, hy + t / 2, hx + t, t / 2),
        "wall_ny": (0, -hy - t / 2, hx + t, t / 2),
    }.items():
        geoms.append(
            f'<geom name="{name}/{side}" type="box" size="{sx:.6g} {sy:.6g} {h / 2:.6g}" '
            f'pos="{px:.6g} {py:.6g} {t + h / 2:.6g}" rgba="{_fmt(rgba)}" {STIFF_CONTACT}/>'
        )
    cover_edge = dims.cover_edge  # x of the plate's inner (uncovered-side) edge
    plate_x = cover_edge + plate.radius
    plate_geoms = _plate_geoms(f"{name}/plate", plate, plate_rgba, plate_rgba, t + h)
    return (
        f'<body name="{name}" pos="{_fmt(pos)}">{_joint(name, free)}'
        f'<inertial pos="0 0 {h / 3:.6g}" mass="{dims.mass}" diaginertia="0.004 0.004 0.006"/>\n'
        + "\n".join(geoms)
        + f'\n<body name="{name}/cover" pos="{plate_x:.6g} 0 0">{plate_geoms}</body>\n</body>'
    )


def geom_names(model, body: str) -> list[str]:
    """Names of the geoms of ``body`` and of its sub-bodies in ``model`` (an ``mujoco.MjModel``)."""
    import mujoco

    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if root < 0:
        raise KeyError(f"no body {body!r} in the model")
    names = []
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        while b != root and b != 0:
            b = int(model.body_parentid[b])
        if b == root:
            names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g))
    return names
