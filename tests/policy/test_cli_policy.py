"""``geoalign policy info``: parameter counts of a preset or a checkpoint."""

from __future__ import annotations

import json

from geoalign_rl.cli import main
from geoalign_rl.policy.checkpoint import save_policy


def test_info_reports_the_paper_preset_size(capsys):
    assert main(["policy", "info", "--preset", "paper", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["variant"] == "geoalign" and 1.0e9 < out["parameters"]["total"] < 1.5e9


def test_info_reads_a_checkpoint(tmp_path, capsys, tiny_policy):
    save_policy(tiny_policy("rgb_only"), tmp_path)
    assert main(["policy", "info", "--ckpt", str(tmp_path)]) == 0  # the checkpoint's variant
    out = capsys.readouterr().out
    assert "variant rgb_only" in out and "gep" not in out
