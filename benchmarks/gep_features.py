"""Speed of the GEP feature path against the official full forward pass, timed side by side.

Measures, in one process and interleaved (A B A B ...) so that load from other processes hits both:

* the matrix-multiply rate of this machine (float32 and, where it runs, bfloat16), on a ViT-S MLP
  sized product and a square 2048 product;
* the official Depth Anything V2 full forward (PyPI ``depth-anything-v2``, imported with stub
  ``cv2``/``torchvision``; if it is not installed, this project's own full ``forward`` in float32
  stands in, and the report says so) on the same V views at the same size, float32;
* :meth:`GEPEncoder.features` (blocks 0-5 + stage-1 reassembly, uint8 input, preprocessing included)
  on the same views in float32 and in bfloat16 autocast, at the ``paper`` (3 x 518) and ``cpu``
  (2 x 112) presets;
* GFLOP/s of the GEP path (FLOPs of the layers it runs, counted analytically) and the bfloat16
  agreement with float32 (cosine similarity, max relative error = max |bf16 - fp32| / max |fp32|).

Run: ``.venv/bin/python benchmarks/gep_features.py [--threads 2] [--ckpt post_trained.pth]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import types
from pathlib import Path

import torch

from geoalign_rl.models.precision import cpu_has_amx as cpu_has_amx_bf16, resolve_precision
from geoalign_rl.models.depth_anything_v2 import load_depth_anything_v2
from geoalign_rl.models.dinov2 import DINOv2
from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder


def official_model():
    """The official model with stub cv2/torchvision, or None when the package is absent."""
    try:
        for name in ("cv2", "torchvision", "torchvision.transforms"):
            if name not in sys.modules:
                mod = types.ModuleType(name)
                mod.INTER_CUBIC, mod.INTER_AREA, mod.INTER_NEAREST, mod.Compose = 2, 3, 0, object
                sys.modules[name] = mod
        sys.modules["torchvision"].transforms = sys.modules["torchvision.transforms"]
        from depth_anything_v2.dpt import DepthAnythingV2 as Official
    except ImportError:
        return None
    return Official(encoder="vits", features=64, out_channels=[48, 96, 192, 384]).eval()


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def matmul_rate(m: int, k: int, n: int, dtype: torch.dtype, reps: int = 10) -> float:
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    a @ b
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * m * k * n / statistics.median(times) / 1e9


def gep_flops(views: int, size: int) -> float:
    """FLOPs of the GEP path per call: patch embed, blocks 0-5, projects[1], resize_layers[1]."""
    g = size // 14
    n = g * g + 1
    patch = 2 * g * g * 384 * 3 * 14 * 14
    blocks = 6 * DINOv2.flops_per_block(n)
    project = 2 * g * g * 384 * 96
    deconv = 2 * (2 * g) ** 2 * 96 * 96  # each output pixel: 96 x 96 MACs (k=2, s=2)
    return views * (patch + blocks + project + deconv)


def interleaved(fns: dict, reps: int) -> dict[str, float]:
    """Median seconds per call of each function, calls interleaved round-robin after one warm-up each."""
    for f in fns.values():
        f()
    times = {k: [] for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--ckpt", type=Path, help="DA-V2 weights for the agreement check (default: random init, seed 0)")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    res: dict = {
        "machine": {"cpu": cpu_name(), "threads": args.threads, "amx_bf16": cpu_has_amx_bf16(), "torch": torch.__version__, "auto_precision": resolve_precision("auto")},
        "matmul_gflops": {
            "fp32_vit_mlp": matmul_rate(3 * 1370, 384, 1536, torch.float32),
            "fp32_2048": matmul_rate(2048, 2048, 2048, torch.float32),
            "bf16_vit_mlp": matmul_rate(3 * 1370, 384, 1536, torch.bfloat16),
            "bf16_2048": matmul_rate(2048, 2048, 2048, torch.bfloat16),
        },
    }
    official = official_model()
    ours_full = load_depth_anything_v2(args.ckpt).eval()
    if official is not None:
        official.load_state_dict(ours_full.state_dict(), strict=True)
    reference_name = "official depth-anything-v2 0.1.0 forward (float32)" if official is not None else "this project's full forward (float32; official package not installed)"
    reference = official if official is not None else ours_full
    res["reference"] = reference_name

    for preset in ("paper", "cpu"):
        enc32 = GEPEncoder(GEPConfig.from_preset(preset, checkpoint=None if args.ckpt is None else str(args.ckpt), precision="float32")).eval()
        enc32.backbone.load_state_dict(ours_full.state_dict())
        encbf = GEPEncoder(enc32.config.replace(precision="bfloat16")).eval()
        encbf.load_state_dict(enc32.state_dict())
        S, V = enc32.config.image_size, enc32.config.num_views
        images = torch.randint(0, 256, (1, V, 3, S, S), dtype=torch.uint8)
        x = torch.randn(V, 3, S, S)  # the official model's full pass on the same views and size
        fns = {
            "official_full_fp32": lambda: reference(x),
            "gep_fp32": lambda: enc32.features(images),
            "gep_bf16": lambda: encbf.features(images),
        }
        with torch.no_grad():
            t = interleaved(fns, args.reps if preset == "paper" else 2 * args.reps)
            f32, fbf = enc32.features(images), encbf.features(images)
        cos = torch.nn.functional.cosine_similarity(f32.flatten(), fbf.flatten(), dim=0).item()
        rel = ((fbf - f32).abs().max() / f32.abs().max()).item()
        flops = gep_flops(V, S)
        row = {
            "views": V,
            "size": S,
            "ms": {k: 1e3 * v for k, v in t.items()},
            "speedup_vs_official_full": {k: t["official_full_fp32"] / v for k, v in t.items() if k != "official_full_fp32"},
            "gep_gflop": flops / 1e9,
            "gep_gflops_achieved": {k: flops / v / 1e9 for k, v in t.items() if k != "official_full_fp32"},
            "bf16_vs_fp32": {"cosine": cos, "max_rel_err": rel},
        }
        res[preset] = row
    print(json.dumps(res, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
