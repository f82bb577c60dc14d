"""End-to-end policy latency: ms per action chunk for every variant at the cpu and paper presets.

Shaped like the paper's runtime table (Appendix "Diagnostics", Table "End-to-end inference
runtime"): one row per variant with its geometry branch and query source, one column per preset,
measured side by side in one run on one machine. One call = one observation (batch 1, all cameras,
the instruction) -> one action chunk of H steps with ``N_ode`` Euler steps, under
``ExplorationType.DETERMINISTIC`` and ``torch.inference_mode``.

Weights are random (no checkpoint downloads here): latency does not depend on their values.
The paper preset (about 1.2 B parameters) is slow on a CPU: time few calls there (``--paper-calls``).

Usage::

    python benchmarks/policy_latency.py                       # both presets, all six variants
    python benchmarks/policy_latency.py --presets cpu --cpu-calls 20
    python benchmarks/policy_latency.py --device cuda --paper-calls 50 --out benchmarks/policy_latency_gpu.md
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_write_text
from geoalign_rl.policy.actor import make_policy
from geoalign_rl.policy.config import QUERY_SOURCE, VARIANTS, GeoAlignConfig

LABELS = {
    "rgb_only": "RGB-only backbone",
    "no_state_queries": "w/o state queries",
    "no_spatial_query": "w/o spatial querying",
    "no_post_training": "w/o post-training",
    "unfrozen_encoder": "w/ unfrozen encoder",
    "geoalign": "**GeoAlign**",
}
ORDER = ("rgb_only", "no_state_queries", "no_spatial_query", "no_post_training", "unfrozen_encoder", "geoalign")
QUERY = {"state": "state", "learned": "learned", "pooled": "pooled (GAP)"}


def observation(config: GeoAlignConfig, device: torch.device) -> TensorDict:
    """One random observation (batch 1) in the actor's input layout."""
    H, W = config.image_size
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (1, 3, H, W), dtype=torch.uint8) for c in config.camera_names}, [1])
    td[keys.STATE] = torch.randn(1, config.state_dim)
    td[keys.INSTRUCTION] = "put the ice cube into the transparent bottle"
    return td.to(device)


def build_variants(preset: str, variants: list[str], device: torch.device) -> dict:
    """The actors of ``variants`` at ``preset``, sharing every stage that is identical across them.

    Only ``geoalign`` is allocated in full; the other variants are built on the meta device and
    take ``geoalign``'s stages where their architecture is the same (all of them except the
    aligner of ``no_state_queries`` / ``no_spatial_query``, which is materialized and initialized
    on its own; ``rgb_only`` shares the flow-matching model inside its head stage). Latency does not depend on weight
    values, and sharing keeps all six paper-preset variants (about 5 GB each unshared) in memory at
    once, so that they can be timed round-robin.
    """
    config = GeoAlignConfig.from_preset(preset, semantic={"instruction_backend": "hashing"})
    with torch.device(device):
        reference = make_policy(config, variant="geoalign").eval()
    actors = {}
    for v in variants:
        if v == "geoalign":
            actors[v] = reference
            continue
        with torch.device("meta"):
            actor = make_policy(config, variant=v)
        for name in list(actor.module.keys()):
            if name == "aligner" and config.query_source(v) != config.query_source("geoalign"):
                stage = actor.module[name].to_empty(device=device)
                for m in stage.modules():
                    if hasattr(m, "reset_parameters"):
                        m.reset_parameters()
                stage.module.aligner.initialize_weights()
            elif actor.module[name].in_keys == reference.module[name].in_keys:
                actor.module[name] = reference.module[name]
            elif name == "head":  # rgb_only's head reads no geometry tokens: share the model only
                actor.stage("head").head = reference.stage("head").head
            else:
                raise RuntimeError(f"stage {name!r} of {v!r} cannot be shared with geoalign's")
        actors[v] = actor.eval()
    return actors


def time_round_robin(actors: dict, config_of: GeoAlignConfig, calls: int, warmup: int, device: torch.device) -> dict:
    """``warmup`` untimed rounds, then ``calls`` rounds of one timed call per variant (ms)."""
    td = observation(config_of, device)
    times: dict[str, list[float]] = {v: [] for v in actors}
    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in range(warmup + calls):
            for v, actor in actors.items():
                if device.type == "cuda":
                    torch.cuda.synchronize()
                t = time.perf_counter()
                actor(td.clone())
                if device.type == "cuda":
                    torch.cuda.synchronize()
                if i >= warmup:
                    times[v].append(1000 * (time.perf_counter() - t))
    out = {}
    for v, ts in times.items():
        out[v] = {
            "params": sum(p.numel() for p in actors[v].parameters()),
            "median": statistics.median(ts),
            "mean": statistics.fmean(ts),
            "std": statistics.stdev(ts) if len(ts) > 1 else 0.0,
            "min": min(ts),
            "calls": len(ts),
        }
    return out


def fmt(r: dict) -> str:
    hz = 1000.0 / r["median"]
    return f"{r['median']:.1f} ({r['mean']:.1f} ± {r['std']:.1f}; min {r['min']:.1f}) / {hz:.2f} Hz"


def table(results: dict, presets: list[str]) -> str:
    head = "| Method | Geo | Query | " + " | ".join(f"{p} preset: median ms (mean ± std; min) / Hz" for p in presets) + " |"
    lines = [head, "|" + "---|" * (3 + len(presets))]
    for v in ORDER:
        if not any((p, v) in results for p in presets):
            continue
        geo = "✗" if v == "rgb_only" else "✓"
        query = "–" if v == "rgb_only" else QUERY[QUERY_SOURCE[v]]
        cells = [fmt(results[(p, v)]) if (p, v) in results else "–" for p in presets]
        lines.append(f"| {LABELS[v]} | {geo} | {query} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| Preset | Variant | Parameters | Timed calls |")
    lines.append("|---|---|---|---|")
    for (p, v), r in results.items():
        lines.append(f"| {p} | {v} | {r['params'] / 1e6:.1f} M | {r['calls']} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="cpu,paper", help="comma-separated presets (default: cpu,paper)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variants (default: all six)")
    ap.add_argument("--cpu-calls", type=int, default=10, help="timed calls per variant at the cpu preset")
    ap.add_argument("--paper-calls", type=int, default=2, help="timed calls per variant at the paper preset")
    ap.add_argument("--warmup", type=int, default=1, help="untimed calls before timing")
    ap.add_argument("--device", default="cpu", help="torch device (cpu or cuda)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--out", type=Path, default=None, help="also write the Markdown table to this file (atomic)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    presets = [p for p in args.presets.split(",") if p]
    variants = [v for v in args.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"unknown variant {v!r}: expected some of {VARIANTS}")
    results = {}
    for p in presets:
        calls = args.paper_calls if p == "paper" else args.cpu_calls
        t0 = time.perf_counter()
        actors = build_variants(p, variants, device)
        print(f"{p}: built {len(actors)} variants in {time.perf_counter() - t0:.1f} s", flush=True)
        for v, r in time_round_robin(actors, actors[variants[0]].config, calls, args.warmup, device).items():
            results[(p, v)] = r
            print(f"{p:6s} {v:18s} {fmt(r)}  [{r['params'] / 1e6:.1f} M params]", flush=True)
        del actors
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
    gpu = torch.cuda.get_device_name(device) if device.type == "cuda" else None
    header = (
        f"Machine: {gpu or platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores visible, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {device}; batch 1, "
        f"warmup {args.warmup}, timed calls cpu={args.cpu_calls} paper={args.paper_calls}; "
        "random weights, DETERMINISTIC exploration, inference_mode."
    )
    text = header + "\n\n" + table(results, presets) + "\n"
    print("\n" + text)
    if args.out is not None:
        atomic_write_text(args.out, text)


if __name__ == "__main__":
    main()
