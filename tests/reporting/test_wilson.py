from __future__ import annotations

import pytest

from geoalign_rl.reporting.wilson import wilson_interval


@pytest.mark.parametrize(
    "k,n,expected",
    [
        (7922, 8000, (98.8, 99.2)),  # paper, LIBERO GeoAlign
        (7759, 8000, (96.6, 97.3)),  # paper, LIBERO RGB-only
        (126, 160, (71.8, 84.4)),  # paper, ALOHA GeoAlign 78.8%
        (104, 160, (57.3, 72.0)),  # paper, ALOHA RGB-only 65.0%
    ],
)
def test_matches_the_papers_intervals(k, n, expected):
    lo, hi = wilson_interval(k, n)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == expected


def test_edges_and_errors():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and 0.8 < lo < 0.9
    with pytest.raises(ValueError, match="successes=3, trials=2"):
        wilson_interval(3, 2)


@pytest.mark.parametrize("n", range(1, 301))
def test_no_successes_has_a_lower_bound_of_exactly_zero(n):
    lo, hi = wilson_interval(0, n)
    assert lo == 0.0 and 0.0 < hi < 1.0


@pytest.mark.parametrize("n", range(1, 301))
def test_all_successes_have_an_upper_bound_of_exactly_one(n):
    lo, hi = wilson_interval(n, n)
    assert hi == 1.0 and 0.0 < lo < 1.0


@pytest.mark.parametrize("n", [1, 2, 3, 7, 10, 13, 20, 160, 299])
def test_the_interval_holds_the_rate_and_stays_in_zero_one(n):
    for k in range(n + 1):
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
