"""The weights the project ships: their digests hold, they load strictly, and a changed file is refused."""

from __future__ import annotations

import re
import shutil
from dataclasses import replace

import pytest

from geoalign_rl import pretrained
from geoalign_rl.pretrained import SHIPPED_POLICIES, ShippedWeightsError, shipped_policy_dir


@pytest.mark.parametrize("name", sorted(SHIPPED_POLICIES))
def test_every_shipped_policy_matches_its_digests_and_loads(name):
    from geoalign_rl.policy.checkpoint import load_policy

    entry = SHIPPED_POLICIES[name]
    actor = load_policy(shipped_policy_dir(name))
    assert actor.config.variant == entry.variant
    assert sorted(p.name for p in entry.path.iterdir() if not p.name.endswith(".md")) == sorted(entry.sha256)
    assert "PENDING" not in entry.result and entry.result
    train = entry.train_argv
    assert train[train.index("--variant") + 1] == entry.variant
    assert entry.collect_argv[entry.collect_argv.index("--task") + 1] == entry.task
    # The observations its demonstrations were recorded with are the ones its config asks evaluation for.
    from geoalign_rl.cli import build_parser
    from geoalign_rl.cli.demos import parse_camera_zoom

    collect = build_parser().parse_args([*entry.collect_argv, "--out", "unused"])
    assert tuple(collect.cameras) == actor.config.camera_names
    assert (collect.image_size, collect.image_size) == actor.config.image_size
    assert parse_camera_zoom(collect.camera_zoom or []) == actor.config.camera_zoom


def test_a_changed_or_missing_file_is_refused(tmp_path, monkeypatch):
    name = sorted(SHIPPED_POLICIES)[0]
    copy = tmp_path / name
    shutil.copytree(SHIPPED_POLICIES[name].path, copy)
    monkeypatch.setattr(pretrained, "WEIGHTS_DIR", tmp_path)
    assert shipped_policy_dir(name) == copy
    weights = copy / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    with pytest.raises(ShippedWeightsError, match="model.safetensors has sha256"):
        shipped_policy_dir(name)
    weights.unlink()
    with pytest.raises(ShippedWeightsError, match="is missing"):
        shipped_policy_dir(name)
    with pytest.raises(KeyError, match="unknown"):
        shipped_policy_dir("no_such_policy")


@pytest.mark.parametrize("change, says", [
    ({"refine_argv": (("kp", ("train", "--demos", "{demo}")),)},
     "refine stage 'kp' argument '{demo}' has {demo}: expected only the placeholders {demos}, {run}, {work}"),
    ({"final_policy": "{out}/policy"}, "final_policy '{out}/policy' has {out}: expected only"),
    ({"refine_argv": (("kp", ("train", "--out", "{work/kp")),)}, "'{work/kp' has a stray brace"),
    ({"refine_argv": (("kp", "train --out {work}"),)}, "expected (name, argv) with a non-empty name and a tuple"),
    ({"refine_argv": (("kp", ()), ("kp", ()))}, "name 'kp' is used twice"),
])
def test_a_bad_refinement_stage_is_refused_when_the_entry_is_made(change, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        replace(SHIPPED_POLICIES["transfer_cube_pixels"], **change)


def test_placeholders_are_replaced_by_the_folders():
    entry = replace(SHIPPED_POLICIES["transfer_cube_pixels"], final_policy="{work}/kp/policy",
                    refine_argv=(("kp", ("train", "--demos", "{demos}", "--init-from", "{run}/policy")),))
    assert entry.refine(demos="D", run="R", work="W") == (("kp", ("train", "--demos", "D", "--init-from", "R/policy")),)
    assert entry.final_policy_dir(demos="D", run="R", work="W").as_posix() == "W/kp/policy"
    shipped = SHIPPED_POLICIES["transfer_cube_pixels"]
    assert shipped.refine_argv == () and shipped.final_policy_dir(demos="D", run="R", work="W").as_posix() == "R/policy"
