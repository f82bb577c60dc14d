"""Success tables in the paper's layout and the evaluation-overview bar chart.

Records are the episode-log dicts (``task``, ``seed``, ``success`` and, for comparisons, ``variant``).
A table has one row per variant and one column per task plus the average, each cell
``rate [low, high]`` in percent with the Wilson 95% interval. The average pools every episode of the
row, as the paper's "Average" rows do (160 ALOHA trials, 8,000 LIBERO rollouts).

Example:
    >>> records = [{"variant": "geoalign", "task": "aloha/plate_top", "seed": s, "success": s < 3}
    ...            for s in range(4)]
    >>> print(markdown_table(summarize(records)))
    | Variant | plate_top | Average |
    | --- | --- | --- |
    | geoalign | 75.0 [30.1, 95.4] | 75.0 [30.1, 95.4] |
"""

from __future__ import annotations

import dataclasses
import os
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from geoalign_rl.atomic import atomic_write
from geoalign_rl.reporting.wilson import wilson_interval

__all__ = ["Cell", "summarize", "markdown_table", "progress_table", "bar_chart"]


@dataclasses.dataclass(frozen=True)
class Cell:
    """Successes out of trials, with the Wilson 95% interval; ``on_demo_seeds`` of the trials ran on the
    policy's own demonstration seeds (``geoalign eval --allow-demo-seeds``), so the cell is not held out.

    Example:
        >>> str(Cell(9, 10)), str(Cell(9, 10, on_demo_seeds=4))
        ('90.0 [59.6, 98.2]', '90.0 [59.6, 98.2] (4 on demo seeds: not held out)')
    """

    successes: int
    trials: int
    on_demo_seeds: int = 0

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)

    def __str__(self) -> str:
        if not self.trials:
            return "-"
        lo, hi = self.interval
        text = f"{100 * self.rate:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
        return text + (f" ({self.on_demo_seeds} on demo seeds: not held out)" if self.on_demo_seeds else "")


def summarize(records: Iterable[dict[str, Any]], average: str = "Average") -> dict[str, dict[str, Cell]]:
    """``{variant: {task: Cell, ..., average: Cell}}``; records without ``variant`` count as ``"policy"``,
    and those marked ``demo_seed`` in ``Cell.on_demo_seeds``."""
    counts: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0, 0]))
    seen: set[tuple[str, str, int]] = set()
    for r in records:
        variant = str(r.get("variant", "policy"))
        key = (variant, str(r["task"]), int(r["seed"]))
        if key in seen:
            raise ValueError(f"episode {key} appears twice: merge logs with merge_logs() first")
        seen.add(key)
        for column in (str(r["task"]), average):
            counts[variant][column][0] += bool(r["success"])
            counts[variant][column][1] += 1
            counts[variant][column][2] += bool(r.get("demo_seed", False))
    return {v: {t: Cell(*c) for t, c in cols.items()} for v, cols in counts.items()}


def _columns(summary: dict[str, dict[str, Cell]], average: str) -> list[str]:
    tasks = sorted({t for cols in summary.values() for t in cols if t != average})
    return [*tasks, average]


def markdown_table(
    summary: dict[str, dict[str, Cell]], *, average: str = "Average", row_order: Sequence[str] | None = None
) -> str:
    """The summary as a Markdown table (task ids shortened to their last path part)."""
    columns = _columns(summary, average)
    rows = list(row_order) if row_order else list(summary)
    header = ["Variant", *(c.split("/")[-1] for c in columns)]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for variant in rows:
        cells = summary.get(variant, {})
        lines.append("| " + " | ".join([variant, *(str(cells.get(c, Cell(0, 0))) for c in columns)]) + " |")
    return "\n".join(lines)


def progress_table(
    records: Iterable[dict[str, Any]], *, average: str = "Average", row_order: Sequence[str] | None = None
) -> str:
    """Mean peak per-step reward (``max_reward``) per variant and task, in percent, as a Markdown table.

    With the ALOHA tasks' staged reward normalized to [0, 1], the peak says how far an episode got
    (below 25: a gripper approaching the object, 25 at contact; 50 and up: the object is held;
    100: success), so the table separates policies whose success rates are all near zero. Each cell is ``mean [low, high]``, a normal-approximation
    95% interval clipped to [0, 100]; records without ``max_reward`` (older logs) are left out.

    Example:
        >>> records = [{"variant": "geoalign", "task": "aloha/plate_top", "seed": s, "max_reward": r}
        ...            for s, r in enumerate([0.25, 0.5, 0.5, 1.0])]
        >>> print(progress_table(records))
        | Variant | plate_top | Average |
        | --- | --- | --- |
        | geoalign | 56.2 [25.4, 87.1] | 56.2 [25.4, 87.1] |
    """
    values: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r.get("max_reward") is None:
            continue
        variant = str(r.get("variant", "policy"))
        for column in (str(r["task"]), average):
            values[variant][column].append(100.0 * float(r["max_reward"]))

    def cell(xs: list[float]) -> str:
        if not xs:
            return "-"
        mean = sum(xs) / len(xs)
        var = sum((x - mean) ** 2 for x in xs) / (len(xs) - 1) if len(xs) > 1 else 0.0
        half = 1.959963984540054 * (var / len(xs)) ** 0.5
        return f"{mean:.1f} [{max(0.0, mean - half):.1f}, {min(100.0, mean + half):.1f}]"

    tasks = sorted({t for cols in values.values() for t in cols if t != average})
    columns = [*tasks, average]
    rows = list(row_order) if row_order else list(values)
    header = ["Variant", *(c.split("/")[-1] for c in columns)]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for variant in rows:
        lines.append("| " + " | ".join([variant, *(cell(values.get(variant, {}).get(c, [])) for c in columns)]) + " |")
    return "\n".join(lines)


def bar_chart(
    summary: dict[str, dict[str, Cell]],
    path: str | os.PathLike,
    *,
    average: str = "Average",
    highlight: str = "geoalign",
    title: str = "Evaluation overview",
) -> Path:
    """Grouped bars (one group per task, one bar per variant) with Wilson error bars, saved as PNG.

    The ``highlight`` variant is drawn in red, as in the paper's evaluation-overview figure; bars of cells
    holding episodes on the policy's demonstration seeds (``Cell.on_demo_seeds``) are hatched, and the
    title says they are not held out.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    columns = _columns(summary, average)
    variants = list(summary)
    width = 0.8 / max(1, len(variants))
    x = np.arange(len(columns))
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(columns) + 2), 3.5))
    greys = plt.cm.Greys(np.linspace(0.35, 0.8, max(1, len(variants))))
    for i, variant in enumerate(variants):
        cells = [summary[variant].get(c, Cell(0, 0)) for c in columns]
        rates = np.array([100 * c.rate if c.trials else 0.0 for c in cells])
        # Clamped at 0: matplotlib refuses a negative error bar, and a rounding error must not crash a report.
        lows = np.array([max(0.0, 100 * (c.rate - c.interval[0])) if c.trials else 0.0 for c in cells])
        highs = np.array([max(0.0, 100 * (c.interval[1] - c.rate)) if c.trials else 0.0 for c in cells])
        color = "tab:red" if variant == highlight else greys[i]
        bars = ax.bar(x + (i - (len(variants) - 1) / 2) * width, rates, width, yerr=[lows, highs],
                      capsize=2, color=color, label=variant)
        for bar, cell in zip(bars, cells):
            if cell.on_demo_seeds:
                bar.set_hatch("//")
    ax.set_xticks(x, [c.split("/")[-1] for c in columns], rotation=30, ha="right")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    marked = any(cell.on_demo_seeds for cells in summary.values() for cell in cells.values())
    ax.set_title(title + ("\n(hatched: on the policy's demonstration seeds, not held out)" if marked else ""))
    ax.legend(fontsize=7, ncols=min(3, len(variants)))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)
    return path
