"""Procedural objects for the MuJoCo RGB-D scenes, and the held-out props of the policy evaluation.

**The library** (:data:`LIBRARY`): nineteen object kinds, each a function of a numpy ``Generator``
that draws its sizes and looks, built from MuJoCo primitives (boxes, spheres, capsules, cylinders,
ellipsoids) and tagged with the pixel class that matters for depth (:data:`PIXEL_CLASSES` of
:mod:`~geoalign_rl.geometry.dataset`):

* ``opaque``: box, cylinder, sphere, capsule, ellipsoid, block stack, mug;
* ``thin``: thin rod, thin plate standing on edge, thin disc on edge, wire ring (capsule segments);
* ``transparent``: open glass box (thin transparent walls), glass pane, glass ball, glass block;
* ``reflective``: mirror box, mirror pane (MuJoCo renders reflections on boxes), chrome cylinder,
  chrome sphere (high specular and shininess).

Opaque and thin objects get a random colour and a builtin texture (flat, checker or gradient, with
random colours); glass is a pale tint with alpha 0.12-0.4; metal is grey with high specular,
shininess and reflectance. Every object stands on the table (its lowest point at ``z = 0`` of its
frame) and knows the radius of its footprint, so a layout can keep objects apart.

**The held-out props** (:data:`HELD_OUT_LAYOUTS`): the objects of the ALOHA geometry suite's
policy-evaluation tasks, built by the tasks' own MJCF builders (:mod:`geoalign_rl.tasks.aloha.objects`)
and placed as those tasks place them (uniformly in the 20 cm square around ``(0, 0.5)``), in their
start or goal arrangement: the covered box with the clear tape, the glass bottle with the ice cube,
the two tape rolls, the plate with the red block. None of them is in the library (its containers
are rectangular, its rings are wire, its discs are small and rimless), so a dataset can keep them
out of training, as the paper keeps its evaluation setup out of its depth data.

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> obj = sample_library_object("glass_box", rng)
    >>> obj.kind, obj.object_class, len(obj.parts), all(p.shape == "box" for p in obj.parts)
    ('glass_box', 'transparent', 5, True)
    >>> obj.look.rgba[3] < 0.5 and obj.radius > 0
    True
    >>> sorted({kind.object_class for kind in LIBRARY.values()})
    ['opaque', 'reflective', 'thin', 'transparent']
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from geoalign_rl.geometry.dataset import PIXEL_CLASSES

__all__ = [
    "Part",
    "Look",
    "SceneObject",
    "ObjectKind",
    "LIBRARY",
    "HELD_OUT_LAYOUTS",
    "OBJECT_CLASSES",
    "sample_library_object",
    "sample_held_out_layout",
    "yaw_quat",
]

# The classes an object can carry (the pixel classes but "scene": the robot, table and floor).
OBJECT_CLASSES = PIXEL_CLASSES[1:]
SHAPES = ("box", "sphere", "capsule", "cylinder", "ellipsoid")
TEXTURES = ("none", "flat", "checker", "gradient")
# Where the held-out props are placed: the tasks' nominal (x, y) and the side of their square (m).
TASK_NOMINAL = (0.0, 0.5)
TASK_REGION = 0.20


@dataclass(frozen=True)
class Part:
    """One primitive geom of an object, in the object's frame (MuJoCo ``size`` and ``quat`` conventions)."""

    shape: str  # one of SHAPES
    size: tuple[float, float, float]  # half-sizes (box, ellipsoid), radius (+ half-length) otherwise
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z

    def bounding_radius(self) -> float:
        """Radius of a sphere around the part's centre that holds it."""
        a, b, c = self.size
        extent = {"box": math.sqrt(a * a + b * b + c * c), "sphere": a, "capsule": a + b,
                  "cylinder": math.hypot(a, b), "ellipsoid": max(a, b, c)}[self.shape]  # fmt: skip
        return extent + math.hypot(self.pos[0], self.pos[1])


@dataclass(frozen=True)
class Look:
    """An object's material: colour (alpha < 1 renders as glass), builtin texture, highlights."""

    rgba: tuple[float, float, float, float]
    texture: str = "none"  # one of TEXTURES ("none": plain colour)
    rgb1: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the texture's two colours
    rgb2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    specular: float = 0.3
    shininess: float = 0.3
    reflectance: float = 0.0  # MuJoCo mirrors the scene on boxes and planes when > 0


@dataclass(frozen=True)
class SceneObject:
    """One object of a scene: a library object (``parts`` + ``look``) or a held-out prop (``mjcf``)."""

    kind: str  # library kind ("glass_box") or held-out prop ("eval/bottle")
    object_class: str  # one of OBJECT_CLASSES, for every pixel of the object
    radius: float  # footprint radius (m), for placement
    parts: tuple[Part, ...] = ()
    look: Look | None = None
    mjcf: Callable[[str], str] | None = None  # held-out props: body name -> a <body> MJCF string
    # Placement on the table (set by the layout): x, y, z of the object's origin (m), yaw (rad).
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def placed(self, x: float, y: float, yaw: float, z: float = 0.0) -> SceneObject:
        """A copy at ``(x, y, z)`` turned by ``yaw``."""
        return SceneObject(self.kind, self.object_class, self.radius, self.parts, self.look, self.mjcf,
                           (float(x), float(y), float(z)), float(yaw))


@dataclass(frozen=True)
class ObjectKind:
    """A library entry: the class of its pixels and a builder ``rng -> (parts, look)``."""

    name: str
    object_class: str
    build: Callable[[np.random.Generator], tuple[tuple[Part, ...], Look]] = field(repr=False)


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about z."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _axis_quat(axis: str, angle: float) -> tuple[float, float, float, float]:
    c, s = math.cos(angle / 2), math.sin(angle / 2)
    return {"x": (c, s, 0.0, 0.0), "y": (c, 0.0, s, 0.0), "z": (c, 0.0, 0.0, s)}[axis]


# -- looks ---------------------------------------------------------------------------------------


def _colour(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(0.05, 1.0, 3))


def _painted(rng: np.random.Generator) -> Look:
    """Opaque: a random colour, three times in four under a builtin texture (flat, checker, gradient) of two random colours."""
    texture = str(rng.choice(TEXTURES))
    return Look(rgba=(*_colour(rng), 1.0), texture=texture, rgb1=_colour(rng), rgb2=_colour(rng),
                specular=float(rng.uniform(0.0, 0.5)), shininess=float(rng.uniform(0.0, 0.6)))


def _glass(rng: np.random.Generator) -> Look:
    """Transparent: a pale tint, alpha 0.12-0.4, glossy."""
    tint = rng.uniform(0.75, 1.0, 3)
    return Look(rgba=(*(float(v) for v in tint), float(rng.uniform(0.12, 0.4))),
                specular=float(rng.uniform(0.5, 1.0)), shininess=float(rng.uniform(0.6, 1.0)))


def _metal(rng: np.random.Generator) -> Look:
    """Reflective: grey with a slight tint, high specular, shininess and reflectance."""
    grey = rng.uniform(0.45, 0.9) * rng.uniform(0.9, 1.0, 3)
    return Look(rgba=(*(float(v) for v in grey), 1.0), specular=float(rng.uniform(0.8, 1.0)),
                shininess=float(rng.uniform(0.8, 1.0)), reflectance=float(rng.uniform(0.4, 0.9)))


# -- shapes (each returns parts with the lowest point at z = 0) ----------------------------------


def _box(rng, a=(0.015, 0.06), b=(0.015, 0.06), c=(0.015, 0.06)) -> tuple[Part, ...]:
    sx, sy, sz = rng.uniform(a[0], a[1]), rng.uniform(b[0], b[1]), rng.uniform(c[0], c[1])
    return (Part("box", (sx, sy, sz), (0.0, 0.0, sz)),)


def _upright_cylinder(rng, r=(0.015, 0.05), h=(0.015, 0.08)) -> tuple[Part, ...]:
    radius, half = rng.uniform(*r), rng.uniform(*h)
    return (Part("cylinder", (radius, half, 0.0), (0.0, 0.0, half)),)


def _sphere(rng, r=(0.015, 0.05)) -> tuple[Part, ...]:
    radius = rng.uniform(*r)
    return (Part("sphere", (radius, 0.0, 0.0), (0.0, 0.0, radius)),)


def _capsule(rng) -> tuple[Part, ...]:
    radius, half = rng.uniform(0.01, 0.03), rng.uniform(0.02, 0.07)
    if rng.random() < 0.5:  # lying
        return (Part("capsule", (radius, half, 0.0), (0.0, 0.0, radius), _axis_quat("y", math.pi / 2)),)
    return (Part("capsule", (radius, half, 0.0), (0.0, 0.0, half + radius)),)


def _ellipsoid(rng) -> tuple[Part, ...]:
    a, b, c = rng.uniform(0.015, 0.06, 3)
    return (Part("ellipsoid", (a, b, c), (0.0, 0.0, c)),)


def _block_stack(rng) -> tuple[Part, ...]:
    parts, z = [], 0.0
    for _ in range(int(rng.integers(2, 4))):
        sx, sy, sz = rng.uniform(0.012, 0.04, 3)
        dx, dy = rng.uniform(-0.01, 0.01, 2)
        parts.append(Part("box", (sx, sy, sz), (dx, dy, z + sz), yaw_quat(rng.uniform(0, math.pi))))
        z += 2 * sz
    return tuple(parts)


def _mug(rng) -> tuple[Part, ...]:
    radius, half = rng.uniform(0.025, 0.045), rng.uniform(0.03, 0.055)
    handle = Part("capsule", (0.006, 0.6 * half, 0.0), (radius + 0.01, 0.0, half))
    return (Part("cylinder", (radius, half, 0.0), (0.0, 0.0, half)), handle)


def _thin_rod(rng) -> tuple[Part, ...]:
    radius, half = rng.uniform(0.0015, 0.004), rng.uniform(0.05, 0.13)
    if rng.random() < 0.7:  # lying on the table
        return (Part("capsule", (radius, half, 0.0), (0.0, 0.0, radius), _axis_quat("y", math.pi / 2)),)
    return (Part("capsule", (radius, half, 0.0), (0.0, 0.0, half + radius)),)  # standing


def _on_edge(rng, shape: str, size: tuple[float, float, float], height: float) -> tuple[Part, ...]:
    """A flat part turned upright (about x), leaning by up to 0.3 rad, bottom on the table."""
    lean = rng.uniform(-0.3, 0.3)
    quat = _axis_quat("x", math.pi / 2 + lean)
    return (Part(shape, size, (0.0, 0.0, height * math.cos(lean)), quat),)


def _thin_plate(rng) -> tuple[Part, ...]:
    sx, sz, t = rng.uniform(0.03, 0.09), rng.uniform(0.03, 0.08), rng.uniform(0.0008, 0.002)
    return _on_edge(rng, "box", (sx, sz, t), sz)


def _thin_disc(rng) -> tuple[Part, ...]:
    radius, t = rng.uniform(0.02, 0.06), rng.uniform(0.0008, 0.002)  # rimless, smaller than a plate
    return _on_edge(rng, "cylinder", (radius, t, 0.0), radius)


def _wire_ring(rng) -> tuple[Part, ...]:
    """A polygon of thin capsules, lying flat or standing up."""
    n, radius, wire = int(rng.integers(5, 11)), rng.uniform(0.03, 0.07), rng.uniform(0.0015, 0.003)
    standing = rng.random() < 0.5
    half = radius * math.sin(math.pi / n)
    parts = []
    for i in range(n):
        theta = 2 * math.pi * (i + 0.5) / n
        u, v = radius * math.cos(math.pi / n) * math.cos(theta), radius * math.cos(math.pi / n) * math.sin(theta)
        if standing:  # the ring in the x-z plane
            pos, quat = (u, 0.0, radius + wire + v), _axis_quat("y", -theta)
        else:  # the ring in the x-y plane
            pos = (u, v, wire)
            quat = _mul(yaw_quat(theta), _axis_quat("x", math.pi / 2))
        parts.append(Part("capsule", (wire, half, 0.0), pos, quat))
    return tuple(parts)


def _glass_box(rng) -> tuple[Part, ...]:
    """An open-top rectangular container: a floor and four thin walls."""
    hx, hy, h, t = rng.uniform(0.03, 0.07), rng.uniform(0.03, 0.07), rng.uniform(0.03, 0.08), rng.uniform(0.0015, 0.003)
    walls = [Part("box", (hx, hy, t), (0.0, 0.0, t))]
    for sx, sy, px, py in ((t, hy, hx - t, 0.0), (t, hy, -hx + t, 0.0), (hx, t, 0.0, hy - t), (hx, t, 0.0, -hy + t)):
        walls.append(Part("box", (sx, sy, h), (px, py, h)))
    return tuple(walls)


def _pane(rng) -> tuple[Part, ...]:
    sx, sz, t = rng.uniform(0.04, 0.1), rng.uniform(0.04, 0.1), rng.uniform(0.002, 0.005)
    return _on_edge(rng, "box", (sx, sz, t), sz)


def _mul(q1, q2) -> tuple[float, float, float, float]:
    """Quaternion product ``q1 * q2`` (w, x, y, z)."""
    w1, x1, y1, z1 = q1
    w2, x2, y2, z2 = q2
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)  # fmt: skip


def _kind(name: str, object_class: str, shape: Callable, look: Callable) -> ObjectKind:
    return ObjectKind(name, object_class, lambda rng: (shape(rng), look(rng)))


# class -> (kind name, shape builder); every kind of a class wears the class's look. The order is
# part of the seeded sampling (append new kinds at the end of a class).
_KINDS = {
    "opaque": (("box", _box), ("cylinder", _upright_cylinder), ("sphere", _sphere), ("capsule", _capsule),
               ("ellipsoid", _ellipsoid), ("block_stack", _block_stack), ("mug", _mug)),
    "thin": (("thin_rod", _thin_rod), ("thin_plate", _thin_plate), ("thin_disc", _thin_disc), ("wire_ring", _wire_ring)),
    "transparent": (("glass_box", _glass_box), ("glass_pane", _pane), ("glass_ball", lambda rng: _sphere(rng, (0.02, 0.05))),
                    ("glass_block", lambda rng: _box(rng, c=(0.01, 0.04)))),
    "reflective": (("mirror_box", _box), ("mirror_pane", _pane), ("chrome_cylinder", _upright_cylinder),
                   ("chrome_sphere", _sphere)),
}  # fmt: skip
_LOOKS = {"opaque": _painted, "thin": _painted, "transparent": _glass, "reflective": _metal}
# name -> kind, every library object kind.
LIBRARY: dict[str, ObjectKind] = {name: _kind(name, c, shape, _LOOKS[c]) for c, kinds in _KINDS.items() for name, shape in kinds}


def sample_library_object(kind: str, rng: np.random.Generator) -> SceneObject:
    """A new object of library ``kind`` (sizes and looks drawn from ``rng``), at the origin."""
    if kind not in LIBRARY:
        raise ValueError(f"object kind {kind!r} is invalid: expected one of {sorted(LIBRARY)}")
    entry = LIBRARY[kind]
    parts, look = entry.build(rng)
    return SceneObject(kind, entry.object_class, max(p.bounding_radius() for p in parts), tuple(parts), look)


# -- held-out props: the ALOHA geometry suite's evaluation objects --------------------------------


def _held_out_props() -> dict[str, tuple[str, float, Callable[[str], str]]]:
    """prop -> (class, footprint radius, body name -> MJCF), from the tasks' own builders."""
    from geoalign_rl.tasks.aloha import objects as props
    from geoalign_rl.tasks.aloha.tape_roll_insertion import BIG_RGBA, SMALL_RGBA

    box = props.COVERED_BOX
    return {
        "covered_box": ("opaque", math.hypot(box.half_x, box.half_y) + box.wall, lambda n: props.covered_box_body(n, free=False)),
        "clear_tape": ("transparent", props.CLEAR_TAPE.outer_radius,
                       lambda n: props.ring_body(n, props.CLEAR_TAPE, rgba=props.CLEAR_TAPE_RGBA, free=False)),
        "bottle": ("transparent", props.BOTTLE.inner_radius + props.BOTTLE.wall, lambda n: props.bottle_body(n, free=False)),
        "ice_cube": ("transparent", props.ICE_CUBE_HALF * math.sqrt(2),
                     lambda n: props.cube_body(n, props.ICE_CUBE_HALF, rgba=props.ICE_RGBA, free=False)),
        "big_tape_roll": ("opaque", props.BIG_TAPE_ROLL.outer_radius,
                          lambda n: props.ring_body(n, props.BIG_TAPE_ROLL, rgba=BIG_RGBA, free=False)),
        "small_tape_roll": ("opaque", props.SMALL_TAPE_ROLL.outer_radius,
                            lambda n: props.ring_body(n, props.SMALL_TAPE_ROLL, rgba=SMALL_RGBA, free=False)),
        "plate": ("opaque", props.PLATE.radius, lambda n: props.plate_body(n, free=False)),
        "block": ("opaque", props.BLOCK_HALF * math.sqrt(2),
                  lambda n: props.cube_body(n, props.BLOCK_HALF, rgba=(0.85, 0.1, 0.1, 1), free=False)),
    }


def _prop(name: str, x: float, y: float, yaw: float, z: float = 0.0) -> SceneObject:
    object_class, radius, mjcf = _held_out_props()[name]
    return SceneObject(f"eval/{name}", object_class, radius, mjcf=mjcf).placed(x, y, yaw, z)


def _two_apart(rng: np.random.Generator, min_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Two (x, y) uniform in the tasks' square, redrawn until ``min_distance`` apart (as the tasks do)."""
    centre = np.asarray(TASK_NOMINAL)
    for _ in range(100):
        a, b = centre + rng.uniform(-TASK_REGION / 2, TASK_REGION / 2, (2, 2))
        if np.linalg.norm(a - b) >= min_distance:
            return a, b
    raise RuntimeError(f"no two positions {min_distance} m apart in the {TASK_REGION} m square")


def _clear_tape_layout(rng: np.random.Generator, goal: bool) -> list[SceneObject]:
    from geoalign_rl.tasks.aloha.objects import COVERED_BOX

    xy = np.asarray(TASK_NOMINAL) + rng.uniform(-TASK_REGION / 2, TASK_REGION / 2, 2)
    yaw = float(rng.choice([0.0, math.pi]) + rng.uniform(-0.3, 0.3))
    local = np.array([0.5 * (-COVERED_BOX.half_x + COVERED_BOX.cover_edge), 0.0]) + rng.uniform([-0.008, -0.015], [0.008, 0.015])
    c, s = math.cos(yaw), math.sin(yaw)
    tape = xy + [c * local[0] - s * local[1], s * local[0] + c * local[1]]
    tape_z = COVERED_BOX.wall
    if goal:  # taken out: held above the box
        tape_z = COVERED_BOX.top + 0.02 + rng.uniform(0.0, 0.08)
    return [_prop("covered_box", *xy, yaw), _prop("clear_tape", *tape, rng.uniform(-math.pi, math.pi), tape_z)]


def _bottle_layout(rng: np.random.Generator, goal: bool) -> list[SceneObject]:
    from geoalign_rl.tasks.aloha.objects import BOTTLE, ICE_CUBE_HALF

    cube, bottle = _two_apart(rng, 0.11)
    if goal:  # the ice cube dropped into the bottle
        cube = bottle + rng.uniform(-0.01, 0.01, 2)
    z = BOTTLE.base if goal else 0.0
    return [_prop("bottle", *bottle, rng.uniform(-math.pi, math.pi)),
            _prop("ice_cube", *cube, rng.uniform(-math.pi, math.pi), z + ICE_CUBE_HALF)]


def _tape_rolls_layout(rng: np.random.Generator, goal: bool) -> list[SceneObject]:
    small, big = _two_apart(rng, 0.12)
    if goal:  # the small roll inserted into the big one
        small = big + rng.uniform(-0.004, 0.004, 2)
    return [_prop("big_tape_roll", *big, rng.uniform(-math.pi, math.pi)),
            _prop("small_tape_roll", *small, rng.uniform(-math.pi, math.pi))]


def _plate_layout(rng: np.random.Generator, goal: bool) -> list[SceneObject]:
    from geoalign_rl.tasks.aloha.objects import BLOCK_HALF, PLATE

    block, plate = _two_apart(rng, 0.14)
    z = 0.0
    if goal:  # the block on the plate
        block, z = plate + rng.uniform(-0.03, 0.03, 2), PLATE.thickness
    return [_prop("plate", *plate, rng.uniform(-math.pi, math.pi)),
            _prop("block", *block, rng.uniform(-math.pi, math.pi), z + BLOCK_HALF)]


# layout -> builder (rng, goal) -> placed props; the tasks of the ALOHA geometry suite.
HELD_OUT_LAYOUTS: dict[str, Callable[[np.random.Generator, bool], list[SceneObject]]] = {
    "clear_tape": _clear_tape_layout,
    "transparent_bottle": _bottle_layout,
    "tape_roll_insertion": _tape_rolls_layout,
    "plate_relations": _plate_layout,
}


def sample_held_out_layout(rng: np.random.Generator, layout: str | None = None) -> tuple[str, list[SceneObject]]:
    """One evaluation task's props in its start or goal arrangement: ``(layout name, placed props)``."""
    names = list(HELD_OUT_LAYOUTS)
    name = layout if layout is not None else names[int(rng.integers(len(names)))]
    if name not in HELD_OUT_LAYOUTS:
        raise ValueError(f"layout {name!r} is invalid: expected one of {names}")
    return name, HELD_OUT_LAYOUTS[name](rng, bool(rng.random() < 0.5))
