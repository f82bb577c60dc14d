"""The package installs under one namespace and lists every subpackage."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_namespaced_subpackages_import():
    import geoalign_rl.envs
    import geoalign_rl.tasks

    assert Path(geoalign_rl.envs.__file__).parent == ROOT / "envs"
    assert Path(geoalign_rl.tasks.__file__).parent == ROOT / "tasks"


@pytest.mark.parametrize("name", ["envs", "tasks"])
@pytest.mark.parametrize("cwd", ["repo", "elsewhere"])
def test_no_top_level_envs_or_tasks(name, cwd, tmp_path):
    where = ROOT if cwd == "repo" else tmp_path
    out = subprocess.run([sys.executable, "-c", f"import {name}"], cwd=where, capture_output=True, text=True)
    assert out.returncode != 0
    assert "ImportError" in out.stderr or "ModuleNotFoundError" in out.stderr


def test_every_package_folder_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    mapping = config["package-dir"]
    found = set()
    for pkg, folder in mapping.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            if "__pycache__" in rel.parts:
                continue
            found.add(".".join([pkg, *rel.parts]))
    # Subfolders of geoalign_rl/ that are themselves mapped (none today) are covered by the mapping.
    assert found - listed == set(), f"add these to [tool.setuptools] packages: {sorted(found - listed)}"
    assert listed - found == set(), f"listed but missing on disk: {sorted(listed - found)}"


def test_no_torchvision_dependency():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    everything = deps["dependencies"] + sum(deps["optional-dependencies"].values(), [])
    assert not [d for d in everything if d.lower().startswith("torchvision")]


def test_test_module_basenames_are_unique():
    """The test folders are not packages, so pytest refuses two test files with the same name."""
    import collections

    tests = Path(__file__).resolve().parent
    names = collections.Counter(p.name for p in tests.rglob("test_*.py"))
    assert not [n for n, c in names.items() if c > 1], f"test files with the same name: {names.most_common(3)}"


@pytest.mark.skipif(os.environ.get("GEOALIGN_EXTRAS", "all") != "all",
                    reason="set-up with GEOALIGN_EXTRAS other than 'all' installs fewer extras")
def test_the_default_setup_has_every_extra_so_no_test_skips_for_a_missing_one():
    """Tests of optional extras `importorskip` their package; the default set-up (`all`) must make them run."""
    import importlib.util

    modules = ("mani_skill", "gym_aloha", "libero", "h5py", "ray", "submitit", "sentence_transformers")
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    assert not missing, f"extras missing from the environment: {missing} (rerun bash scripts/setup.sh)"
