"""The rung-1 policies kept in ``benchmarks/ladder_policies``: each is what its manifest says it is."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from geoalign_rl.policy.checkpoint import load_policy, read_demo_seeds, weights_digest

FOLDER = Path(__file__).resolve().parents[2] / "benchmarks" / "ladder_policies"
MANIFEST = json.loads((FOLDER / "manifest.json").read_text())["policies"]


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_a_kept_policy_loads_matches_its_digest_and_never_saw_its_test_seeds(name):
    entry = MANIFEST[name]
    assert weights_digest(FOLDER / name) == entry["sha256"]
    actor = load_policy(FOLDER / name)  # strict: config and weights agree
    assert actor.config.oracle_state and not actor.config.camera_names  # rung 1: state only
    seen = read_demo_seeds(FOLDER / name)[entry["task"]]
    test = set(range(entry["test"]["seed"], entry["test"]["seed"] + entry["test"]["episodes"]))
    assert len(seen) == entry["demonstrations_kept"] and not seen & test  # a test its demonstrations never touched
    assert 0 <= entry["test"]["successes"] <= entry["test"]["episodes"]
    assert f"| {name} | {min(test)}-{max(test)} |" in (FOLDER / "README.md").read_text()
