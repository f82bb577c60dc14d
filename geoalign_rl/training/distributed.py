"""Data-parallel training under ``torchrun``: process group, DDP / FSDP2 wrapping, full checkpoints.

The :class:`~geoalign_rl.training.trainer.Trainer` uses this module when it runs in more than one
process (``torchrun --nproc-per-node N -m geoalign_rl.cli train ...``); one process is the default
and needs none of it.

* :func:`init_distributed` reads torchrun's ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` and starts the
  process group: NCCL on GPUs (one per local rank), gloo on CPUs. Without torchrun it returns a
  one-process :class:`DistributedContext` and starts nothing.
* :func:`wrap_model` wraps the loss module: ``"ddp"`` is PyTorch ``DistributedDataParallel``
  (replicated weights, averaged gradients); ``"fsdp"`` is FSDP2 ``fully_shard`` on every DiT block of
  the action head and on the root (weights, gradients and AdamW states sharded over the ranks: the
  ZeRO-3 layout, the role DeepSpeed ZeRO-2 plays in the paper).
* Checkpoints are world-size free: :func:`full_state_dicts` gathers the full model and optimizer
  state (the same layout as ``module.state_dict()`` / ``optimizer.state_dict()`` of one process),
  rank 0 writes it, and :func:`load_full_state_dicts` loads it back into any world size.
* :func:`estimate_memory` is the per-rank memory estimate printed at start.

Example:
    >>> ctx = init_distributed()  # not under torchrun: one process, no process group
    >>> ctx.world_size, ctx.is_main, ctx.rank_slice(8)
    (1, True, slice(0, 8, None))
    >>> est = estimate_memory(torch.nn.Linear(1000, 1000), world_size=4, strategy="fsdp", micro_batch=2)
    >>> est.total / 1e6  # (4 bytes of weights + 4 of grads + 8 of AdamW) x 1,001,000 params / 4 ranks
    4.004
"""

from __future__ import annotations

import contextlib
import os
import types
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from geoalign_rl.progress import get_logger

__all__ = [
    "DistributedContext",
    "init_distributed",
    "destroy_distributed",
    "launched_by_torchrun",
    "wrap_model",
    "gradient_sync",
    "full_state_dicts",
    "load_full_state_dicts",
    "MemoryEstimate",
    "estimate_memory",
    "policy_activation_bytes",
]

log = get_logger(__name__)

STRATEGIES = ("ddp", "fsdp")


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands in a data-parallel run (one process: rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None  # "nccl" | "gloo"; None when no process group was started

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes checkpoints, metrics and plots."""
        return self.rank == 0

    def rank_slice(self, n: int) -> slice:
        """This rank's contiguous share of a global batch of ``n`` (``n`` must divide evenly)."""
        if n % self.world_size:
            raise ValueError(f"a global batch of {n} does not split over {self.world_size} ranks: "
                             f"use a batch_size divisible by the world size")
        per = n // self.world_size
        return slice(self.rank * per, (self.rank + 1) * per)

    def barrier(self) -> None:
        if self.is_distributed:
            dist.barrier()

    def mean(self, value: torch.Tensor) -> torch.Tensor:
        """The mean of ``value`` over the ranks (``value`` itself in one process)."""
        if not self.is_distributed:
            return value
        value = value.detach().to(self.device, torch.float64).clone()
        dist.all_reduce(value, op=dist.ReduceOp.SUM)
        return value / self.world_size


def launched_by_torchrun() -> bool:
    """True when torchrun (or another launcher) set ``WORLD_SIZE`` and ``RANK`` for this process."""
    return "WORLD_SIZE" in os.environ and "RANK" in os.environ


def init_distributed(device: str = "auto") -> DistributedContext:
    """Starts the process group from torchrun's environment (once) and returns this process's context.

    Args:
        device: ``"auto"`` (this rank's GPU when CUDA is available, else the CPU), ``"cuda"`` or
            ``"cpu"``. NCCL is used on GPUs, gloo on CPUs.
    """
    if device not in ("auto", "cuda", "cpu"):
        raise ValueError(f"device={device!r} is invalid: expected 'auto', 'cuda' or 'cpu'")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device='cuda' was asked for, but torch sees no CUDA device: use device='cpu'")
    use_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
    if not launched_by_torchrun() or int(os.environ["WORLD_SIZE"]) == 1:
        return DistributedContext(device=torch.device("cuda" if use_cuda else "cpu"))
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if use_cuda:
        if local_rank >= torch.cuda.device_count():
            raise RuntimeError(f"local rank {local_rank} has no GPU: this node has {torch.cuda.device_count()}; "
                               "start torchrun with --nproc-per-node at most the number of GPUs")
        torch.cuda.set_device(local_rank)
        dev, backend = torch.device("cuda", local_rank), "nccl"
    else:
        dev, backend = torch.device("cpu"), "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, device_id=dev if use_cuda else None)
    return DistributedContext(rank=rank, world_size=world, local_rank=local_rank, device=dev, backend=backend)


def destroy_distributed() -> None:
    """Ends the process group if one was started."""
    if dist.is_initialized():
        dist.destroy_process_group()


# -- wrapping ---------------------------------------------------------------------------------
def _shard_units(module: nn.Module) -> list[nn.Module]:
    """The modules FSDP2 shards one by one: every DiT block (the bulk of the paper preset)."""
    from geoalign_rl.models.dit import DiTBlock

    return [m for m in module.modules() if isinstance(m, DiTBlock)]


def ddp_options(module: nn.Module) -> dict[str, bool]:
    """``DistributedDataParallel`` keywords for ``module``: ``static_graph`` where a part of it never gets
    a gradient, which DDP's reducer otherwise waits for (it fails at the second step). That is a semantic
    encoder built without views (a camera-less policy, or ``GeoAlignConfig.head_reads_images=False``): its
    image tokenizer exists, so the state dict keeps one layout, but never runs. A static graph (the same
    parameters used at every step) lets DDP learn which ones on the first step; ``find_unused_parameters``
    cannot, as it looks for the graph's tensors in the forward's output, here a TensorDict."""
    from geoalign_rl.models.semantic_encoder import SemanticEncoder

    unused = any(isinstance(m, SemanticEncoder) and m.num_views == 0 for m in module.modules())
    return {"static_graph": unused}


def wrap_model(module: nn.Module, ctx: DistributedContext, strategy: str) -> nn.Module:
    """Moves ``module`` to ``ctx.device`` and wraps it for data parallelism; returns what to call.

    ``"ddp"`` returns a ``DistributedDataParallel`` around ``module``; ``"fsdp"`` shards ``module``
    in place with FSDP2 (``fully_shard`` per DiT block, then the root) and returns it. In one
    process ``module`` is returned as it is.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy={strategy!r} is invalid: expected one of {STRATEGIES}")
    if not ctx.is_distributed:
        return module
    module.to(ctx.device)
    if strategy == "ddp":
        from torch.nn.parallel import DistributedDataParallel

        ids = [ctx.device.index] if ctx.device.type == "cuda" else None
        return DistributedDataParallel(module, device_ids=ids, gradient_as_bucket_view=True, **ddp_options(module))
    from torch.distributed.device_mesh import init_device_mesh
    from torch.distributed.fsdp import fully_shard

    from torchrl.objectives import LossModule

    if isinstance(module, LossModule):
        # TorchRL's named_parameters (which hides target-network parameters) lacks the
        # remove_duplicate argument that FSDP2 passes; a loss without target networks loses nothing.
        if any(n.startswith("_target") for n, _ in nn.Module.named_parameters(module)):
            raise NotImplementedError("strategy='fsdp' does not shard a loss with target networks: use 'ddp'")
        module.named_parameters = types.MethodType(nn.Module.named_parameters, module)
    mesh = init_device_mesh(ctx.device.type, (ctx.world_size,))
    for unit in _shard_units(module):
        fully_shard(unit, mesh=mesh)
    fully_shard(module, mesh=mesh)
    return module


def gradient_sync(model: nn.Module, enabled: bool):
    """Context in which backward reduces gradients over the ranks only if ``enabled`` (accumulation)."""
    from torch.nn.parallel import DistributedDataParallel

    if isinstance(model, DistributedDataParallel):
        return contextlib.nullcontext() if enabled else model.no_sync()
    if hasattr(model, "set_requires_gradient_sync"):  # an FSDP2 module
        model.set_requires_gradient_sync(enabled)
    return contextlib.nullcontext()


# -- world-size free checkpoints --------------------------------------------------------------
def _options(**kw):
    from torch.distributed.checkpoint.state_dict import StateDictOptions

    return StateDictOptions(full_state_dict=True, **kw)


def full_state_dicts(
    module: nn.Module, optimizer: torch.optim.Optimizer, strategy: str, ctx: DistributedContext,
    group_names: list[list[str]],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The full model and optimizer state dicts, in one process's layout (a collective under FSDP2).

    ``module`` is the unwrapped module (sharded in place under FSDP2); ``group_names`` are the
    parameter names of each optimizer group, in order. Under FSDP2 ranks other than 0 get empty dicts.
    """
    if not ctx.is_distributed or strategy == "ddp":  # replicated: rank 0's own state is the full state
        return module.state_dict(), optimizer.state_dict()
    from torch.distributed.checkpoint.state_dict import get_model_state_dict, get_optimizer_state_dict

    model_sd = get_model_state_dict(module, options=_options(cpu_offload=True))
    optim_sd = get_optimizer_state_dict(module, optimizer, options=_options(cpu_offload=True))
    if not ctx.is_main:
        return {}, {}
    index = {name: i for i, name in enumerate(n for names in group_names for n in names)}
    # One process's layout: parameter i is the i-th of the optimizer's groups, in order.
    groups = [{**g, "params": [index[n] for n in names]} for g, names in zip(optim_sd["param_groups"], group_names)]
    return model_sd, {"state": {index[n]: s for n, s in optim_sd["state"].items()}, "param_groups": groups}


def load_full_state_dicts(
    module: nn.Module, optimizer: torch.optim.Optimizer, model_sd: dict[str, Any], optim_sd: dict[str, Any],
    strategy: str, ctx: DistributedContext, group_names: list[list[str]],
) -> None:
    """Loads full state dicts (from :func:`full_state_dicts`, any world size) on every rank."""
    if not ctx.is_distributed or strategy == "ddp":
        module.load_state_dict(model_sd)
        optimizer.load_state_dict(optim_sd)
        return
    from torch.distributed.checkpoint.state_dict import set_model_state_dict, set_optimizer_state_dict

    names = [n for group in group_names for n in group]
    saved = [len(g["params"]) for g in optim_sd["param_groups"]]
    if saved != [len(g) for g in group_names]:
        raise ValueError(f"the checkpoint's optimizer has parameter groups of sizes {saved}: "
                         f"this model has {[len(g) for g in group_names]}")
    groups = [{**g, "params": list(names_)} for g, names_ in zip(optim_sd["param_groups"], group_names)]
    fqn_sd = {"state": {names[int(i)]: s for i, s in optim_sd["state"].items()}, "param_groups": groups}
    set_model_state_dict(module, model_sd, options=_options())
    set_optimizer_state_dict(module, optimizer, fqn_sd, options=_options())


# -- memory estimate --------------------------------------------------------------------------
@dataclass(frozen=True)
class MemoryEstimate:
    """Rough bytes per rank: fp32 weights, fp32 gradients, AdamW moments and activations."""

    params: float
    grads: float
    optimizer: float
    activations: float
    world_size: int
    strategy: str

    @property
    def total(self) -> float:
        return self.params + self.grads + self.optimizer + self.activations

    def __str__(self) -> str:
        gib = 2.0**30
        return (f"memory estimate per rank ({self.strategy}, world size {self.world_size}): "
                f"weights {self.params / gib:.2f} GiB + grads {self.grads / gib:.2f} + AdamW {self.optimizer / gib:.2f} "
                f"+ activations {self.activations / gib:.2f} (rough) = {self.total / gib:.2f} GiB")


def estimate_memory(
    module: nn.Module, *, world_size: int, strategy: str, micro_batch: int,
    activation_bytes_per_sample: float = 0.0,
) -> MemoryEstimate:
    """Per-rank memory of data-parallel training of ``module`` (works on the meta device).

    fp32 master weights (4 bytes per parameter), fp32 gradients and two AdamW moments (4 + 8 bytes per
    trainable parameter). ``"fsdp"`` divides all three by the world size; ``"ddp"`` and one process
    replicate them. Activations are ``micro_batch * activation_bytes_per_sample`` (see
    :func:`policy_activation_bytes`); DDP's gradient buckets are views of the gradients (no copy).
    """
    strategy = strategy if world_size > 1 else "none"
    total = sum(p.numel() for p in module.parameters())
    trainable = sum(p.numel() for p in module.parameters() if p.requires_grad)
    shards = world_size if strategy == "fsdp" else 1
    return MemoryEstimate(
        params=4.0 * total / shards,
        grads=4.0 * trainable / shards,
        optimizer=8.0 * trainable / shards,
        activations=float(micro_batch) * activation_bytes_per_sample,
        world_size=world_size,
        strategy=strategy,
    )


def _layer_bytes(tokens: int, width: int, heads: int, context: int = 0) -> float:
    """Saved activations of one transformer layer for one sample at 16 bits (Korthikanti et al. 2022:
    ``34 s h + 5 a s^2``), plus the keys/values and scores of a cross-attention over ``context`` tokens."""
    return 34.0 * tokens * width + 5.0 * heads * tokens * tokens + 4.0 * context * width + 5.0 * heads * tokens * context


def policy_activation_bytes(config, precision: str = "float32") -> float:
    """Rough activation bytes per training sample of a :class:`~geoalign_rl.policy.config.GeoAlignConfig`.

    Counts the trained transformers: the semantic encoder's layers over image and instruction tokens
    and the action head's DiT (state, future and action tokens; cross-attention to ``C``). The frozen
    GEP backbone runs without storing activations; the aligner and the small MLPs are left out.
    """
    sem, head = config.semantic, config.head
    views = len(config.camera_names) if config.head_reads_images else 0  # the views the semantic encoder reads
    vision = views * (sem.image_size // sem.patch_size) ** 2 + sem.num_instruction_tokens
    geo = config.aligner.num_queries if config.variant != "rgb_only" else 0
    tokens = 1 + head.num_future_tokens + config.horizon
    total = sem.width_layers * _layer_bytes(vision, config.d_v, sem.num_heads)
    for i in range(head.depth):
        cross = not (head.interleave_self_attention and i % 2 == 1)
        total += _layer_bytes(tokens, head.width, head.num_heads, vision + geo if cross else 0)
    return total * (2.0 if precision == "float32" else 1.0)
