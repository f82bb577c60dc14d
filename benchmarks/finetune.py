"""Before/after success of DSRL fine-tuning on one task, on the same evaluation seeds.

Runs (or resumes) ``geoalign finetune``'s loop in RUN, then compares the base policy's evaluation
(``RUN/eval/episodes.base.jsonl``) with the latest fine-tuned one (``RUN/eval/episodes.t<N>.jsonl``)
and prints a Markdown section with Wilson 95% intervals, the machine and the settings. An
improvement is called significant only when each point estimate lies outside the other's interval.
With ``--report-only`` nothing is trained: the section is built from what RUN holds.

Usage::

    python benchmarks/finetune.py --ckpt POLICY_DIR --task aloha/transfer_cube --out RUN --preset cpu
    python benchmarks/finetune.py --ckpt POLICY_DIR --task aloha/transfer_cube --out RUN --report-only

The section goes in ``benchmarks/FINETUNE.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

from geoalign_rl.rendering import configure_rendering

configure_rendering()


def compare(run: Path) -> dict:
    """Successes/trials and Wilson intervals of the base and the latest fine-tuned evaluation of ``run``."""
    from geoalign_rl.reporting.episode_log import EpisodeLog
    from geoalign_rl.reporting.wilson import wilson_interval

    logs = sorted((run / "eval").glob("episodes.t*.jsonl"))
    out = {}
    for name, path in (("base", run / "eval" / "episodes.base.jsonl"), ("finetuned", logs[-1] if logs else None)):
        records = EpisodeLog(path).records() if path is not None and path.is_file() else []
        k, n = sum(bool(r["success"]) for r in records), len(records)
        out[name] = {"label": path.name[len("episodes."):-len(".jsonl")] if path else None, "successes": k, "trials": n,
                     "rate": k / n if n else float("nan"), "interval": wilson_interval(k, n),
                     "seeds": sorted(int(r["seed"]) for r in records)}
    b, f = out["base"], out["finetuned"]
    out["same_seeds"] = b["seeds"] == f["seeds"]
    out["significant_gain"] = bool(b["trials"] and f["trials"] and f["rate"] > b["interval"][1] and b["rate"] < f["interval"][0])
    return out


def section(run: Path, args: argparse.Namespace) -> str:
    cmp = compare(run)
    meta = json.loads((run / "run.json").read_text())
    cfg = meta["config"]

    def cell(d):
        if not d["trials"]:
            return "-"
        lo, hi = d["interval"]
        return f"{d['successes']}/{d['trials']} = {100 * d['rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"

    lines = [
        f"### {meta['task']}: DSRL ({cfg['algorithm']}, {cfg['reward']} reward)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, no GPU ({platform.platform()}); shared with other jobs.",
        f"Base policy: `{meta['base_policy']}`. Run: `{run}`.",
        f"Settings: `{json.dumps({k: cfg[k] for k in ('total_transitions', 'noise_bound', 'hidden', 'layers', 'utd_ratio', 'batch_size', 'warmup_transitions', 'lr', 'gamma', 'eval_episodes', 'eval_seed')})}`",
        f"Command: `python benchmarks/finetune.py --ckpt {args.ckpt} --task {args.task} --out {run} --preset {args.preset}"
        + "".join(f" --{k.replace('_', '-')} {v}" for k, v in (("transitions", args.transitions), ("eval_every", args.eval_every),
                                                             ("eval_episodes", args.eval_episodes)) if v is not None) + "`",
        "",
        "| Policy | Evaluation | Success [Wilson 95%] |",
        "| --- | --- | --- |",
        f"| base (frozen, zero noise) | {cmp['base']['label']} | {cell(cmp['base'])} |",
        f"| fine-tuned (noise policy mean) | {cmp['finetuned']['label']} | {cell(cmp['finetuned'])} |",
        "",
        f"Same seeds: {cmp['same_seeds']}. Gain outside both intervals: {cmp['significant_gain']}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", type=Path, required=True, help="base policy checkpoint directory")
    p.add_argument("--task", required=True)
    p.add_argument("--out", type=Path, required=True, help="run directory (resumed when it exists)")
    p.add_argument("--preset", default="cpu", choices=("cpu", "cpu_dense", "paper", "tiny"))
    p.add_argument("--transitions", type=int, help="total transitions (default: the preset's)")
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--report-only", action="store_true", help="only build the section from RUN")
    args = p.parse_args()
    if not args.report_only:
        from geoalign_rl.finetune.config import FinetuneConfig
        from geoalign_rl.finetune.dsrl import DSRLTrainer

        given = {"total_transitions": args.transitions, "eval_episodes": args.eval_episodes, "eval_every": args.eval_every}
        cfg = FinetuneConfig.from_preset(args.preset, **{k: v for k, v in given.items() if v is not None})
        result = DSRLTrainer(args.ckpt, args.out, cfg, task=args.task).train()
        print(json.dumps(result, default=str))
    text = section(args.out, args)
    (args.out / "FINETUNE_section.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
