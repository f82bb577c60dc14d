"""How far each variant's episodes got: median peak reward and how many reached contact or held the object.

Reads an ablation's per-episode logs (``eval/episodes.<variant>.jsonl``, the records ``geoalign eval``
writes) and prints, per variant, the success count, the mean and median of the episode's peak
normalized reward (percent, the progress table's unit), and how many episodes reached each stage of
the ALOHA tasks' staged dense reward: stage 1 (the reach term is at its maximum: gripper in contact)
and stage 2 (the object is grasped and held). Stage ``k`` starts at ``k / max_dense_reward`` of the
normalized reward, read from each task file (25% / 50% for the four-stage tasks, 20% / 40% for
transparent_bottle).

Run::

    .venv/bin/python benchmarks/ablation_progress.py benchmarks/ablation_aloha_cpu/eval
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import geoalign_rl  # noqa: F401  (registers the task files)
from geoalign_rl.tasks.registry import get_task


def stage_reached(task: str, max_reward: float, stage: int) -> bool:
    """Whether a peak normalized reward of ``max_reward`` on ``task`` reached stage ``stage``."""
    return max_reward >= stage / get_task(task).env_kwargs["task"].max_dense_reward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("eval_dir", type=Path, help="a directory of episodes.<variant>.jsonl logs")
    args = ap.parse_args()
    logs = sorted(args.eval_dir.glob("episodes.*.jsonl"))
    if not logs:
        raise SystemExit(f"no episodes.<variant>.jsonl in {args.eval_dir}: expected an ablation's eval/ directory")
    print("| variant | episodes | successes | mean peak reward % | median % | reached contact | held the object |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for log in logs:
        records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        peaks = [r["max_reward"] for r in records]
        contact = sum(stage_reached(r["task"], r["max_reward"], 1) for r in records)
        held = sum(stage_reached(r["task"], r["max_reward"], 2) for r in records)
        print(f"| {log.name.split('.')[1]} | {len(records)} | {sum(r['success'] for r in records)} "
              f"| {100 * statistics.mean(peaks):.2f} | {100 * statistics.median(peaks):.2f} | {contact} | {held} |")


if __name__ == "__main__":
    main()
