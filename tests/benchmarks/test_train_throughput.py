"""benchmarks/train_throughput.py: its examples, the report, and one timed child run on a tiny store."""

from __future__ import annotations

import argparse
import doctest
import json

import pytest


def test_examples(benchmark_script):
    module = benchmark_script("train_throughput")
    assert doctest.testmod(module, verbose=False).failed == 0


def test_report_gives_ratios_and_cache_over_live(benchmark_script):
    tp = benchmark_script("train_throughput")
    configs = tp.configurations(["rgb_only", "geoalign"], "both")
    curve = [2.0, 1.5]
    results = {}
    for (v, m), (base, now) in zip(configs, [(10, 30), (8, 40), (4, 8)]):
        results[("base", v, m)] = [{"samples_per_s": base, "losses": curve}] * 3
        results[("now", v, m)] = [{"samples_per_s": now, "losses": [2.0, 1.5 * (1 + 1e-7)]}] * 3
    lines = tp.report(results, configs)
    assert "| rgb_only | - | 10.0 | 30.0 | 3.00 | 1.0e-07 |" in lines  # medians, ratio, largest relative loss change
    assert any(line.startswith("| geoalign | cache | 8.0 | 40.0 | 5.00 |") for line in lines)
    assert "| geoalign | 2.00 | 5.00 |" in lines  # cache / live: baseline 8/4, now 40/8


@pytest.mark.slow
def test_child_run_times_a_real_training(benchmark_script, aloha_shaped_store, capsys):
    """The child mode trains the cpu preset on a store and prints its steady rate and loss curve."""
    from pathlib import Path

    tp = benchmark_script("train_throughput")
    args = argparse.Namespace(tree=str(Path(tp.REPO)), variant="rgb_only", demos=str(aloha_shaped_store), steps=2,
                              warmup=1, threads=1, feature_cache=None)
    tp.run_child(args)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["samples_per_s"] > 0 and len(out["losses"]) == 3


@pytest.mark.slow
def test_eval_mode_times_every_mode_and_prints_the_min_speedup(benchmark_script, tmp_path, capsys, monkeypatch):
    """--eval --quick with this tree as its own baseline: a fresh tiny policy, a row per mode whose records
    all equal the baseline's, and the min speedup last."""
    import re
    import sys

    tp = benchmark_script("train_throughput")
    monkeypatch.setattr(sys, "argv", ["train_throughput.py", "--eval", "--quick", "--work", str(tmp_path),
                                      "--baseline-tree", str(tp.REPO), "--threads", "1"])
    tp.main()
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("saving a fresh tiny rgb_only policy") and lines[1].startswith("machine: ")
    assert "flags" in lines[1] and "torch threads per run: 1" in lines[2]
    rows = [line for line in lines if line.startswith("| rgb_only | aloha/transfer_cube |")]
    assert [row.split(" | ")[2] for row in rows] == ["base", "envs", "frames", "now"]
    assert all(row.endswith("| 3/3 |") for row in rows), rows  # the same episodes in every mode
    assert re.fullmatch(r"min speedup over baseline: \d+\.\d\d", lines[-1]), lines[-1]
