"""Run-time choice of float32 or bfloat16 autocast, and the one AMX check the package uses.

bfloat16 pays off on CPUs with AMX tile units (Intel Sapphire Rapids and later: roughly 4x the float32
matrix-multiply rate) and on CUDA GPUs; elsewhere bfloat16 matmuls are emulated and slower than
float32. ``"auto"`` therefore picks bfloat16 only where it is detected at run time: a CUDA device, or
a CPU whose ``/proc/cpuinfo`` flags include ``amx_bf16`` or whose torch CPU capability names AMX.
Nothing is assumed about the machine. :func:`cpu_has_amx` is the only AMX check in the package: the
trainer's bf16 warning, ``geoalign doctor`` and the benchmarks all call it.

Example:
    >>> resolve_precision("float32")
    'float32'
    >>> resolve_precision("auto") in ("float32", "bfloat16")
    True
    >>> import torch
    >>> with autocast_context("float32", torch.device("cpu")):
    ...     torch.ones(2, 2).matmul(torch.ones(2, 2)).dtype
    torch.float32
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import torch

__all__ = ["PRECISIONS", "cpu_has_amx", "resolve_precision", "autocast_context"]

PRECISIONS = ("float32", "bfloat16", "auto")


@functools.cache
def cpu_has_amx() -> bool:
    """Whether this CPU has AMX bfloat16 tiles (``/proc/cpuinfo`` flag ``amx_bf16`` or torch's capability)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        if line.startswith("flags"):
            return "amx_bf16" in line.split()
    capability = getattr(torch.backends.cpu, "get_cpu_capability", lambda: "")()
    return "AMX" in str(capability).upper()


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``"float32"`` or ``"bfloat16"`` for ``precision`` in :data:`PRECISIONS` on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r} is invalid: expected one of {PRECISIONS}")
    if precision != "auto":
        return precision
    if torch.device(device).type == "cuda":
        return "bfloat16"
    return "bfloat16" if cpu_has_amx() else "float32"


def autocast_context(precision: str, device: torch.device | str = "cpu") -> contextlib.AbstractContextManager:
    """An autocast context for ``precision`` (resolved with :func:`resolve_precision`) on ``device``."""
    device = torch.device(device)
    if resolve_precision(precision, device) == "bfloat16":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
