"""Wilson score confidence intervals for success rates.

Example:
    >>> lo, hi = wilson_interval(7922, 8000)  # the paper's LIBERO average, 99.0% [98.8, 99.2]
    >>> round(100 * lo, 1), round(100 * hi, 1)
    (98.8, 99.2)
    >>> [round(100 * x, 1) for x in wilson_interval(0, 20)]
    [0.0, 16.1]
"""

from __future__ import annotations

import math

__all__ = ["wilson_interval"]


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of ``successes / trials`` (95% for the default ``z``)."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got successes={successes}, trials={trials}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
