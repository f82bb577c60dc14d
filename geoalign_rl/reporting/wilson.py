"""Wilson score confidence intervals for success rates.

Example:
    >>> lo, hi = wilson_interval(7922, 8000)  # the paper's LIBERO average, 99.0% [98.8, 99.2]
    >>> round(100 * lo, 1), round(100 * hi, 1)
    (98.8, 99.2)
    >>> [round(100 * x, 1) for x in wilson_interval(0, 20)]
    [0.0, 16.1]
    >>> wilson_interval(0, 3)[0], wilson_interval(10, 10)[1]  # exact at the ends, not 1e-17 or 1 - 1e-16
    (0.0, 1.0)
"""

from __future__ import annotations

import math

__all__ = ["wilson_interval"]


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of ``successes / trials`` (95% for the default ``z``).

    Always ``0 <= low <= successes / trials <= high <= 1``; ``low`` is exactly 0 when there are no
    successes and ``high`` exactly 1 when every trial succeeded (the formula alone misses both by a
    rounding error for many ``trials``, which gave negative error bars).
    """
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got successes={successes}, trials={trials}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    lo = 0.0 if successes == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if successes == trials else max(p, min(1.0, centre + half))
    return lo, hi
