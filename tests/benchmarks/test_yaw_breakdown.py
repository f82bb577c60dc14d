"""``benchmarks/yaw_breakdown.py``: success per bin of the block's yaw modulo 90 degrees."""

import json
import math

import pytest


def test_yaw_folds_into_the_squares_fundamental_domain(benchmark_script):
    fold = benchmark_script("yaw_breakdown").yaw_mod_90
    assert fold(math.radians(44.0)) == pytest.approx(44.0)
    assert fold(math.radians(46.0)) == pytest.approx(-44.0)  # the expert's jump is at +-45
    assert fold(math.radians(-180.0 + 10.0)) == pytest.approx(10.0)


def test_every_episode_lands_in_one_bin(benchmark_script, tmp_path, capsys):
    script = benchmark_script("yaw_breakdown")
    log = tmp_path / "eval"
    log.mkdir()
    rows = [{"task": "aloha/plate_top", "seed": s, "success": s % 2 == 0} for s in range(2000, 2008)]
    rows.append({"task": "aloha/transfer_cube", "seed": 1, "success": True})  # another task: not counted
    (log / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert script.main([str(log), "--task", "aloha/plate_top", "--bins", "0", "22.5", "45"]) == 0
    out = capsys.readouterr().out
    table = [line for line in out.splitlines() if line.startswith("| 0-") or line.startswith("| 22.5-")]
    assert len(table) == 2 and "8 episodes (8 seeds)" in out
    cells = [line.split("|") for line in table]
    assert sum(int(c[2]) for c in cells) == 8 and sum(int(c[3]) for c in cells) == 4


def test_bad_bins_and_empty_logs_are_one_line_errors(benchmark_script, tmp_path, capsys):
    script = benchmark_script("yaw_breakdown")
    with pytest.raises(SystemExit):
        script.main([str(tmp_path), "--task", "aloha/plate_top", "--bins", "10", "60"])
    assert "--bins [10.0, 60.0] is invalid" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main([str(tmp_path), "--task", "aloha/plate_top"])
    assert "has no episodes*.jsonl" in capsys.readouterr().err
