"""The object library: every kind builds, is seeded and tagged; the evaluation's props are held out of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoalign_rl.geometry.object_library import (
    HELD_OUT_LAYOUTS,
    LIBRARY,
    OBJECT_CLASSES,
    SHAPES,
    sample_held_out_layout,
    sample_library_object,
)


def test_library_has_every_class_and_a_dozen_kinds():
    assert len(LIBRARY) >= 12
    by_class = {c: [k for k, v in LIBRARY.items() if v.object_class == c] for c in OBJECT_CLASSES}
    assert set(OBJECT_CLASSES) == {"opaque", "transparent", "thin", "reflective"}
    assert all(len(kinds) >= 3 for kinds in by_class.values()), by_class


@pytest.mark.parametrize("kind", sorted(LIBRARY))
def test_every_kind_is_seeded_and_stands_on_the_table(kind):
    a = sample_library_object(kind, np.random.default_rng(3))
    assert a == sample_library_object(kind, np.random.default_rng(3))  # same seed, same object
    assert a != sample_library_object(kind, np.random.default_rng(4))
    assert a.mjcf is None and a.parts and all(p.shape in SHAPES for p in a.parts)
    assert all(p.pos[2] > 0 for p in a.parts) and 0 < a.radius < 0.3
    thickness = min(min(s for s in p.size if s > 0) for p in a.parts)  # half-size or radius (m)
    if a.object_class == "thin":
        assert thickness <= 0.004
    if a.object_class == "transparent":
        assert a.look.rgba[3] <= 0.4
    else:
        assert a.look.rgba[3] == 1.0
    assert (a.look.reflectance > 0) == (a.object_class == "reflective")


def test_held_out_props_come_only_from_the_tasks_builders():
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(40):
        layout, props = sample_held_out_layout(rng)
        seen.add(layout)
        assert props and all(p.kind.startswith("eval/") and p.mjcf is not None and not p.parts for p in props)
        # near the tasks' 20 cm square around (0, 0.5) (the tape lies up to 6 cm off the box's centre)
        assert all(abs(p.pos[0]) <= 0.16 and abs(p.pos[1] - 0.5) <= 0.16 for p in props)
        xml = props[0].mjcf("obj00")
        assert xml.startswith('<body name="obj00"') and "freejoint" not in xml  # static
    assert seen == set(HELD_OUT_LAYOUTS) == {"clear_tape", "transparent_bottle", "tape_roll_insertion", "plate_relations"}
    bottle = dict((p.kind, p) for p in sample_held_out_layout(rng, "transparent_bottle")[1])["eval/bottle"]
    assert bottle.object_class == "transparent"
    # no library object is a round container, a wide band or a plate-sized disc
    for kind in LIBRARY:
        obj = sample_library_object(kind, np.random.default_rng(1))
        assert not obj.kind.startswith("eval/")
        discs = [p for p in obj.parts if p.shape == "cylinder" and p.size[1] < 0.003]
        assert all(p.size[0] <= 0.06 for p in discs)  # the plate's radius is 0.085
    with pytest.raises(ValueError, match="layout 'kitchen' is invalid"):
        sample_held_out_layout(rng, "kitchen")
    with pytest.raises(ValueError, match="object kind 'vase' is invalid"):
        sample_library_object("vase", rng)


def test_goal_layouts_put_one_prop_into_the_other():
    rng = np.random.default_rng(0)
    for _ in range(20):
        _, props = sample_held_out_layout(rng, "tape_roll_insertion")
        big, small = props
        gap = math.hypot(big.pos[0] - small.pos[0], big.pos[1] - small.pos[1])
        assert gap < 0.01 or gap >= 0.12  # inserted (goal) or apart (start)
