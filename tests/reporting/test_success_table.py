from __future__ import annotations

import pytest

from geoalign_rl.reporting.success_table import bar_chart, markdown_table, progress_table, summarize


def records():
    out = []
    for variant, rate in (("rgb_only", 0.5), ("geoalign", 0.75)):
        for task in ("aloha/a", "aloha/b"):
            for seed in range(4):
                out.append({"variant": variant, "task": task, "seed": seed, "success": seed < 4 * rate})
    return out


def test_summary_pools_the_average():
    s = summarize(records())
    assert (s["geoalign"]["Average"].successes, s["geoalign"]["Average"].trials) == (6, 8)
    assert s["rgb_only"]["aloha/a"].rate == 0.5


def test_markdown_rows_in_order():
    table = markdown_table(summarize(records()), row_order=["rgb_only", "geoalign"])
    lines = table.splitlines()
    assert lines[0] == "| Variant | a | b | Average |"
    assert lines[2].startswith("| rgb_only | 50.0 [") and lines[3].startswith("| geoalign | 75.0 [")


def test_duplicates_are_refused():
    with pytest.raises(ValueError, match="appears twice"):
        summarize(records() + records()[:1])


def test_bar_chart_writes_png(tmp_path):
    path = bar_chart(summarize(records()), tmp_path / "overview.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_progress_table_means_peak_rewards_and_skips_old_records():
    records = [{"variant": "a", "task": "t1", "seed": 0, "max_reward": 0.5},
               {"variant": "a", "task": "t2", "seed": 0, "max_reward": 1.0},
               {"variant": "a", "task": "t2", "seed": 1, "max_reward": 1.0},
               {"variant": "b", "task": "t1", "seed": 0},  # a log written before max_reward existed
               {"variant": "b", "task": "t1", "seed": 1, "max_reward": 0.0}]
    lines = progress_table(records, row_order=["b", "a"]).splitlines()
    assert lines[0] == "| Variant | t1 | t2 | Average |"
    assert lines[2] == "| b | 0.0 [0.0, 0.0] | - | 0.0 [0.0, 0.0] |"
    assert lines[3].startswith("| a | 50.0 [50.0, 50.0] | 100.0 [100.0, 100.0] | 83.3 [")


# n where the unclamped Wilson bounds at k=0 / k=n missed 0 / 1 by one rounding error, which gave a
# negative error bar and made matplotlib raise.
EDGE_TRIALS = (3, 6, 7, 10, 12, 13, 14, 24, 200)


@pytest.mark.parametrize("n", EDGE_TRIALS)
def test_bar_chart_draws_all_or_nothing_rows(tmp_path, n):
    recs = [{"variant": variant, "task": "aloha/a", "seed": s, "success": variant == "geoalign"}
            for variant in ("geoalign", "rgb_only") for s in range(n)]
    summary = summarize(recs)
    assert (summary["geoalign"]["Average"].successes, summary["rgb_only"]["Average"].successes) == (n, 0)
    path = bar_chart(summary, tmp_path / "overview.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bar_chart_clamps_error_bars_that_round_below_zero(tmp_path, monkeypatch):
    # The chart does not rely on wilson_interval being exact: an interval a rounding error off the
    # rate still draws.
    from geoalign_rl.reporting import success_table

    monkeypatch.setattr(success_table, "wilson_interval",
                        lambda k, n: (k / n + 1e-12, min(1.0, k / n + 0.1)) if k < n else (0.8, k / n - 1e-12))
    summary = summarize([{"task": "aloha/a", "seed": s, "success": s < 2} for s in range(3)]
                        + [{"task": "aloha/b", "seed": s, "success": True} for s in range(3)])
    path = bar_chart(summary, tmp_path / "overview.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
