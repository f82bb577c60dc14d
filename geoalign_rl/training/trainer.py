"""The resumable training loop for a TorchRL ``LossModule``.

A run lives in one directory::

    run_dir/
      checkpoints/last.pt     resumable state (weights, optimizer, schedule, RNG states, step)
      scalars/*.csv           TorchRL CSVLogger metrics (loss, lr, samples/s)
      loss.png                the loss curve, redrawn at every checkpoint

Resuming is exact: the checkpoint holds the global torch RNG (flow noise, flow time, dropout,
augmentation) and the data generator, so an interrupted run that resumes from ``last.pt`` reaches
the same weights as an uninterrupted one with the same seed. Checkpoints are written atomically
(:func:`~geoalign_rl.atomic.atomic_torch_save`: on a full disk, one ``OSError`` naming the file,
the previous ``last.pt`` kept and no temporary file left), at every ``ckpt_every`` steps, at the
end, and when the run is interrupted with Ctrl-C or SIGTERM (``kill``, ``timeout``, a scheduler's
preemption, ``docker stop``), which then raises ``KeyboardInterrupt`` so the process exits non-zero.
A damaged ``last.pt`` is refused by name (:class:`UnreadableCheckpointError`); a resumed run drops
the metric rows logged after its checkpoint, so each step is logged once.

Data parallelism (``torchrun --nproc-per-node N``, see :mod:`geoalign_rl.training.distributed`):
every rank draws the same global batch of ``batch_size`` from the same data generator (with the
same augmentation), takes its contiguous share and splits it into ``grad_accum`` micro-batches;
the gradients are averaged over ranks (DDP or FSDP2) and micro-batches. The global batch, the
schedule and the checkpoint do not depend on the world size, so N processes reach the weights of
one (up to floating-point order) when ``sample``/``transform`` draw all per-sample randomness into
the batch (the policy's loss does: :meth:`~geoalign_rl.policy.loss.FlowMatchingLoss.draw_sample_randomness`).
Rank 0 writes the full (unsharded) checkpoint, which resumes in any world size.

Checkpoint selection is the same for every variant: the final checkpoint (the weights after the
last step) is the one evaluated. No validation-based picking.

Example:
    >>> import tempfile, torch
    >>> from torchrl.objectives import LossModule
    >>> from tensordict import TensorDict
    >>> class Quadratic(LossModule):
    ...     def __init__(self):
    ...         super().__init__()
    ...         self.w = torch.nn.Parameter(torch.ones(3))
    ...     def forward(self, td):
    ...         return TensorDict({"loss_fit": ((self.w - td["x"]) ** 2).mean()}, [])
    >>> sample = lambda g, n: TensorDict({"x": torch.zeros(n, 3)}, [n])
    >>> cfg = TrainConfig.from_preset("tiny", steps=6, log_every=2, ckpt_every=3)
    >>> result = Trainer(Quadratic(), sample, cfg, tempfile.mkdtemp(), show_progress=False).train()
    >>> result["step"], result["loss"] < 1.0
    (6, True)
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from geoalign_rl.atomic import atomic_torch_save, atomic_write, atomic_write_text
from geoalign_rl.models.precision import cpu_has_amx
from geoalign_rl.progress import get_logger, progress
from geoalign_rl.run_lock import run_lock
from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.distributed import (
    DistributedContext,
    estimate_memory,
    full_state_dicts,
    gradient_sync,
    load_full_state_dicts,
    wrap_model,
)

__all__ = ["Trainer", "UnreadableCheckpointError", "cosine_with_warmup", "load_train_state"]

log = get_logger(__name__)

Sampler = Callable[[torch.Generator, int], TensorDictBase]


def cosine_with_warmup(step: int, total: int, warmup: int) -> float:
    """Learning-rate multiplier: linear warm-up to 1 over ``warmup`` steps, then cosine to 0.

    >>> [round(cosine_with_warmup(s, 10, 2), 3) for s in (0, 1, 2, 6, 10)]
    [0.5, 1.0, 1.0, 0.5, 0.0]
    """
    if step < warmup:
        return (step + 1) / warmup
    progress_ = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress_)))


def _scalar_row_step(line: str) -> int | None:
    """The step of a CSVLogger row ``"step,value"``; ``None`` for a line that is not one.

    >>> _scalar_row_step("12,0.5"), _scalar_row_step("12"), _scalar_row_step("")
    (12, None, None)
    """
    step, sep, value = line.partition(",")
    try:
        float(value)
        return int(float(step)) if sep else None
    except ValueError:
        return None


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a ``KeyboardInterrupt`` so it takes Ctrl-C's path (save, then exit non-zero)."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """While active, SIGTERM raises :class:`_Terminated`; the previous handler is restored after.

    Off the main thread (where Python cannot install signal handlers) it does nothing.

    >>> before = signal.getsignal(signal.SIGTERM)
    >>> with _sigterm_as_interrupt():
    ...     signal.getsignal(signal.SIGTERM) is before
    False
    >>> signal.getsignal(signal.SIGTERM) is before
    True
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        # Raised on every SIGTERM, as Ctrl-C is: a second one during the save leaves the last complete
        # last.pt (writes are atomic), and a first one swallowed somewhere cannot make the run unkillable.
        raise _Terminated(f"signal {signum} (SIGTERM)")

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        # None: a handler installed outside Python, which cannot be reinstalled; the default is closest.
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def _ema_avg_fn(max_decay: float):
    """``AveragedModel`` update with Diffusion Policy's warm-up: ``decay_t = min(max, 1 - (1 + t)^-0.75)``.

    Integer and bool tensors (index buffers such as the action codec's relative dims) are copied:
    averaging them would truncate ``7 * 0.999 + 7 * 0.001`` to 6.

    >>> f = _ema_avg_fn(0.999)
    >>> f(torch.tensor([7, 3]), torch.tensor([7, 3]), torch.tensor(500)).tolist()
    [7, 3]
    >>> round(float(f(torch.tensor(0.0), torch.tensor(1.0), torch.tensor(1))), 4)  # t = 1: decay 1 - 2^-0.75
    0.5946
    """

    def avg(averaged: torch.Tensor, current: torch.Tensor, num_averaged: torch.Tensor) -> torch.Tensor:
        if not current.is_floating_point():  # integer and bool buffers (indices, flags) are copied, never averaged
            return current
        decay = min(max_decay, 1.0 - (1.0 + float(num_averaged)) ** -0.75)
        return averaged * decay + current * (1.0 - decay)

    return avg


class _BatchPrefetcher:
    """Makes the training batches one step ahead, on a background thread (``Trainer(prefetch=True)``).

    ``make(generator)`` runs on one worker thread, batch after batch, so the batches and their order
    are the ones the loop would have made itself. :attr:`generator_state` is the data generator's
    state after the last batch handed out: what a checkpoint holds (the generator itself may be
    making the next batch already), and where :meth:`close` puts the generator back.
    """

    def __init__(self, make: Callable[[torch.Generator], TensorDictBase], generator: torch.Generator):
        self.make, self.generator = make, generator
        self.generator_state = generator.get_state()
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="train-batches")
        self._next: concurrent.futures.Future | None = None

    def _make(self) -> tuple[TensorDictBase, torch.Tensor]:
        batch = self.make(self.generator)
        return batch, self.generator.get_state()

    def get(self, more: bool) -> TensorDictBase:
        """The next batch; the one after it is started when ``more`` steps follow."""
        future = self._next or self._pool.submit(self._make)
        self._next = None
        batch, self.generator_state = future.result()  # the worker's exception, if any, is raised here
        if more:
            self._next = self._pool.submit(self._make)
        return batch

    def close(self) -> None:
        """Drops the batch being made and puts the generator back after the last batch handed out."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.generator.set_state(self.generator_state)


class UnreadableCheckpointError(ValueError):
    """A training checkpoint that does not load (truncated, overwritten, not a checkpoint at all)."""


# what every checkpoint written by Trainer.state_dict holds
_CHECKPOINT_KEYS = ("step", "model", "optimizer", "scheduler", "torch_rng", "data_rng", "config")


def load_train_state(path: str | os.PathLike) -> dict[str, Any]:
    """Loads a training checkpoint safely (``weights_only=True``).

    Raises:
        UnreadableCheckpointError: ``path`` is damaged or is no training checkpoint (one line, naming it).
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError):
        raise  # the file system's own message names the path
    except Exception as err:  # unpickling, zip, EOF and storage errors of a damaged file
        first = str(err).strip().split(". ")[0].splitlines()[0][:120] if str(err).strip() else ""
        size = os.path.getsize(path)
        reason = f"{type(err).__name__}{': ' + first if first else ''}; {size} bytes"
        raise UnreadableCheckpointError(_unreadable(path, reason)) from err
    missing = [k for k in _CHECKPOINT_KEYS if k not in state] if isinstance(state, dict) else None
    if missing is None or missing:
        reason = f"a {type(state).__name__}" if missing is None else f"no {missing}"
        raise UnreadableCheckpointError(_unreadable(path, reason))
    return state


def _unreadable(path: str | os.PathLike, reason: str) -> str:
    return f"{path} is not a readable training checkpoint ({reason}): delete it to start over, or restore it"


class Trainer:
    """Trains ``loss_module`` on batches from ``sample`` and checkpoints so a run can resume.

    Args:
        loss_module: a TorchRL ``LossModule``; every ``loss_*`` entry it returns is summed.
        sample: ``sample(generator, batch_size)`` returns one training batch; all of its randomness
            must come from ``generator`` so that the data order resumes exactly.
        config: the :class:`TrainConfig`.
        run_dir: where checkpoints, metrics and plots go; an existing ``checkpoints/last.pt`` there
            is resumed from.
        param_groups: optimizer parameter groups (e.g. a lower-lr group for an unfrozen encoder);
            defaults to every trainable parameter of ``loss_module``.
        transform: applied to each batch before the loss (augmentation), with the data generator.
        show_progress: draw a progress bar.
        distributed: this process's place in a data-parallel run (from
            :func:`~geoalign_rl.training.distributed.init_distributed`); ``None`` is one process.
            The module is moved to its device (also in one process) and, in several, wrapped with
            ``config.strategy``.
        activation_bytes_per_sample: for the memory estimate logged at start (0: weights only).
        validate: ``validate(module) -> {name: value}``, called with the loss module (its moving
            average when ``ema_decay > 0``) in eval mode every ``config.val_every`` steps and at the
            end; each value is logged as ``scalars/<name>.csv``. It must not draw from the global RNG.
        prefetch: make the next batch (``sample`` and ``transform``) on a background thread while the
            current step runs; the batches, their order and the checkpoints stay the same, provided
            ``sample`` and ``transform`` draw only from the generator they are given (not the global
            RNG) and read nothing the step changes. Pays where a core is left over for it.
    """

    def __init__(
        self,
        loss_module: LossModule,
        sample: Sampler,
        config: TrainConfig,
        run_dir: str | os.PathLike,
        *,
        param_groups: list[dict[str, Any]] | None = None,
        transform: Callable[[TensorDictBase, torch.Generator], TensorDictBase] | None = None,
        show_progress: bool = True,
        distributed: DistributedContext | None = None,
        activation_bytes_per_sample: float = 0.0,
        validate: Callable[[torch.nn.Module], dict[str, float]] | None = None,
        prefetch: bool = False,
    ) -> None:
        self.loss_module = loss_module
        self.prefetch = prefetch
        self._prefetcher: _BatchPrefetcher | None = None  # while training with prefetch
        self.validate = validate
        self.sample = sample
        self.config = config
        self.run_dir = Path(run_dir)
        self.transform = transform
        self.dist = distributed or DistributedContext()
        self.device = None if distributed is None else self.dist.device  # None: leave module and batches as they are
        if self.device is not None:
            loss_module.to(self.device)
        self.show_progress = show_progress and self.dist.is_main
        if param_groups is None:
            param_groups = [{"params": [p for p in loss_module.parameters() if p.requires_grad]}]
        param_groups = [{**g, "params": list(g["params"])} for g in param_groups]
        if not any(len(g["params"]) for g in param_groups):
            raise ValueError("the loss module has no trainable parameters")
        per_rank = config.batch_size // self.dist.world_size
        if config.batch_size % (self.dist.world_size * config.grad_accum):
            raise ValueError(f"batch_size={config.batch_size} does not split into {self.dist.world_size} ranks x "
                             f"grad_accum={config.grad_accum} micro-batches: use a multiple of "
                             f"{self.dist.world_size * config.grad_accum}")
        self.memory_estimate = estimate_memory(loss_module, world_size=self.dist.world_size, strategy=config.strategy,
                                               micro_batch=per_rank // config.grad_accum,
                                               activation_bytes_per_sample=activation_bytes_per_sample)
        self.group_names: list[list[str]] = []  # parameter names per group (FSDP2 replaces the parameters)
        if self.dist.is_distributed:
            name_of = {id(p): n for n, p in loss_module.named_parameters()}
            if any(id(p) not in name_of for g in param_groups for p in g["params"]):
                raise ValueError("data-parallel training needs every optimized parameter inside loss_module")
            self.group_names = [[name_of[id(p)] for p in g["params"]] for g in param_groups]
        self.model = wrap_model(loss_module, self.dist, config.strategy)
        if self.dist.is_distributed:
            named = dict(loss_module.named_parameters())
            param_groups = [{**g, "params": [named[n] for n in names]} for g, names in zip(param_groups, self.group_names)]
        # foreach: each update op runs over all parameter tensors at once (torch's default only on CUDA);
        # on CPU the same values as the per-tensor loop, in half its time for the policy's ~120 tensors.
        self.optimizer = torch.optim.AdamW(
            param_groups, lr=config.lr, weight_decay=config.weight_decay, betas=tuple(config.betas), foreach=True
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: cosine_with_warmup(s, config.steps, config.warmup_steps)
        )
        self.ema = None  # the weights' moving average (TrainConfig.ema_decay > 0)
        if config.ema_decay > 0:
            if self.dist.is_distributed and config.strategy == "fsdp":
                raise ValueError("TrainConfig.ema_decay > 0 is not supported with strategy='fsdp' (sharded weights): "
                                 "use ema_decay=0 or strategy='ddp'")
            self.ema = torch.optim.swa_utils.AveragedModel(loss_module, avg_fn=_ema_avg_fn(config.ema_decay),
                                                           use_buffers=True)
        self.data_rng = torch.Generator().manual_seed(config.seed)
        self.step = 0
        self.last_loss = float("nan")  # loss of the last optimizer step

    # -- checkpoints ------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoints" / "last.pt"

    def state_dict(self) -> dict[str, Any]:
        """The full training state (a collective under FSDP2; only rank 0's is complete)."""
        model_sd, optim_sd = full_state_dicts(self.loss_module, self.optimizer, self.config.strategy, self.dist,
                                              self.group_names)
        return {
            "step": self.step,
            "loss": self.last_loss,  # the last step's loss, reported again when a finished run is resumed
            "model": model_sd,
            "optimizer": optim_sd,
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "data_rng": self.data_rng.get_state() if self._prefetcher is None else self._prefetcher.generator_state,
            "config": json.dumps(self.config.to_dict()),
            **({} if self.ema is None else {"ema": self.ema.state_dict()}),
        }

    def save(self) -> Path:
        """Writes ``last.pt`` (rank 0; every rank must call it under FSDP2) and waits for it."""
        state = self.state_dict()
        if self.dist.is_main:
            atomic_torch_save(self.checkpoint_path, state)
        self.dist.barrier()
        return self.checkpoint_path

    def resume(self) -> bool:
        """Loads ``checkpoints/last.pt`` if present; refuses one written with another config."""
        if not self.checkpoint_path.exists():
            return False
        state = load_train_state(self.checkpoint_path)
        saved = {**TrainConfig.ADDED_FIELDS, **json.loads(state["config"])}  # a checkpoint of older code
        saved = {k: v for k, v in saved.items() if k not in TrainConfig.EXECUTION_FIELDS}
        if saved != self.config.result_dict():
            current = self.config.result_dict()
            diff = sorted(k for k in {*saved, *current} if saved.get(k) != current.get(k))
            raise ValueError(
                f"{self.checkpoint_path} was written with a different TrainConfig (fields {diff}); "
                "use another run directory or the same settings"
            )
        load_full_state_dicts(self.loss_module, self.optimizer, state["model"], state["optimizer"],
                              self.config.strategy, self.dist, self.group_names)
        self.scheduler.load_state_dict(state["scheduler"])
        if self.ema is not None:
            self.ema.load_state_dict(state["ema"])
        torch.set_rng_state(state["torch_rng"])
        self.data_rng.set_state(state["data_rng"])
        self.step = int(state["step"])
        self.last_loss = float(state.get("loss", float("nan")))  # absent in checkpoints of older versions
        log.info("resumed %s at step %d", self.checkpoint_path, self.step)
        return True

    # -- the loop ---------------------------------------------------------------------------
    def train(self, stop_after: int | None = None) -> dict[str, Any]:
        """Runs until ``config.steps``; returns the final step, loss and wall time.

        Args:
            stop_after: stop (with a checkpoint) once this step is reached, e.g. to split a run over
                jobs with a time limit; rerunning resumes it. ``None`` runs to ``config.steps``.
        """
        if stop_after is not None and not 0 < stop_after <= self.config.steps:
            raise ValueError(f"stop_after={stop_after} is invalid: expected a step in [1, {self.config.steps}]")
        # Rank 0 holds the run directory: a second process resuming it at the same time is refused.
        # SIGTERM saves like Ctrl-C (the handler is installed for the whole run, restored after it).
        with run_lock(self.run_dir) if self.dist.is_main else contextlib.nullcontext(), _sigterm_as_interrupt():
            return self._train(stop_after)

    def _train(self, stop_after: int | None) -> dict[str, Any]:
        last = self.config.steps if stop_after is None else stop_after
        from torchrl.record.loggers.csv import CSVLogger

        torch.manual_seed(self.config.seed)
        self.resume()
        cfg, ctx = self.config, self.dist
        if ctx.is_main:  # rows logged after the checkpoint (a crash, a kill) are logged again from here on
            self._drop_scalar_rows_after(self.step)
        logger = CSVLogger(exp_name=".", log_dir=str(self.run_dir)) if ctx.is_main else None
        if self.device is not None:
            device_type = self.device.type
        else:
            device_type = "cuda" if torch.cuda.is_available() else "cpu"
        if cfg.precision == "bfloat16" and device_type == "cpu" and not cpu_has_amx() and ctx.is_main:
            log.warning("bfloat16 autocast on a CPU without AMX (no amx_bf16 in /proc/cpuinfo) is usually "
                        "slower than float32: consider precision='float32' here")
        autocast = (
            torch.autocast(device_type, dtype=torch.bfloat16)
            if cfg.precision == "bfloat16"
            else contextlib.nullcontext()
        )
        if ctx.is_main:
            log.info("%s (micro-batch %d x %d accumulation steps per rank, global batch %d)",
                     self.memory_estimate, cfg.batch_size // ctx.world_size // cfg.grad_accum, cfg.grad_accum,
                     cfg.batch_size)
        bar = progress(
            total=self.config.steps, initial=self.step, desc="train", enabled=self.show_progress
        )
        last_loss, t0, seen = self.last_loss, time.perf_counter(), 0
        self.loss_module.train()
        if self.prefetch:
            self._prefetcher = _BatchPrefetcher(self._make_batch, self.data_rng)
        try:
            while self.step < last:
                if self._prefetcher is None:
                    batch = self._make_batch(self.data_rng)
                else:
                    batch = self._prefetcher.get(more=self.step + 1 < last)
                if ctx.is_distributed:  # this rank's share of the global batch
                    batch = batch[ctx.rank_slice(batch.batch_size[0])]
                if self.device is not None:
                    batch = batch.to(self.device)
                self.optimizer.zero_grad(set_to_none=True)
                loss = torch.zeros((), dtype=torch.float64)
                terms: dict[str, float] = {}  # each loss_* entry, for the metrics when there are several
                micro = batch.split(batch.batch_size[0] // cfg.grad_accum) if cfg.grad_accum > 1 else (batch,)
                for k, part in enumerate(micro):
                    with gradient_sync(self.model, k == len(micro) - 1), autocast:
                        out = self.model(part)
                        part_loss = sum(v for k_, v in out.items() if k_.startswith("loss_")) / len(micro)
                    part_loss.backward()
                    loss += part_loss.detach().double().cpu()
                    for k_, v in out.items():
                        if k_.startswith("loss_"):
                            terms[k_] = terms.get(k_, 0.0) + float(v.detach()) / len(micro)
                loss = ctx.mean(loss)
                if self.config.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(
                        [p for g in self.optimizer.param_groups for p in g["params"]], self.config.grad_clip
                    )
                self.optimizer.step()
                self.scheduler.step()
                if self.ema is not None:
                    self.ema.update_parameters(self.loss_module)
                self.step += 1
                seen += self.config.batch_size
                last_loss = self.last_loss = float(loss.detach())
                if not math.isfinite(last_loss):
                    raise FloatingPointError(f"loss is {last_loss} at step {self.step}")
                if logger is not None and (self.step % self.config.log_every == 0 or self.step == self.config.steps):
                    rate = seen / max(1e-9, time.perf_counter() - t0)
                    logger.log_scalar("loss", last_loss, step=self.step)
                    if len(terms) > 1:  # e.g. loss_flow and loss_pose (this rank's share under torchrun)
                        for name, value in terms.items():
                            logger.log_scalar(name, value, step=self.step)
                    logger.log_scalar("lr", self.scheduler.get_last_lr()[0], step=self.step)
                    logger.log_scalar("samples_per_s", rate, step=self.step)
                    bar.set_postfix(loss=f"{last_loss:.4f}", samples_s=f"{rate:.1f}")
                bar.update(1)
                if self.validate is not None and ctx.is_main and (
                        self.step % self.config.val_every == 0 or self.step == self.config.steps):
                    self._run_validation(logger)
                if self.step % self.config.ckpt_every == 0 or self.step in (last, self.config.steps):
                    self.save()
                    if ctx.is_main:
                        self._plot()
        except KeyboardInterrupt:
            if ctx.is_distributed and cfg.strategy == "fsdp":  # saving is a collective: ranks may be gone
                log.warning("interrupted at step %d: the last periodic checkpoint stays in %s",
                            self.step, self.checkpoint_path)
                raise
            if ctx.is_main:
                atomic_torch_save(self.checkpoint_path, self.state_dict())
            log.warning("interrupted: saved step %d to %s; rerun the same command to resume",
                        self.step, self.checkpoint_path)
            raise
        finally:
            bar.close()
            if self._prefetcher is not None:
                self._prefetcher.close()
                self._prefetcher = None
        return {"step": self.step, "loss": last_loss, "wall_s": time.perf_counter() - t0}

    def _make_batch(self, generator: torch.Generator) -> TensorDictBase:
        """One global training batch: ``sample``, then ``transform``, both drawing from ``generator``."""
        batch = self.sample(generator, self.config.batch_size)
        return batch if self.transform is None else self.transform(batch, generator)

    def _run_validation(self, logger) -> None:
        module = self.loss_module if self.ema is None else self.ema.module
        module.eval()
        try:
            with torch.no_grad():
                metrics = self.validate(module)
        finally:
            self.loss_module.train()
        for name, value in metrics.items():
            if logger is not None:
                logger.log_scalar(name, float(value), step=self.step)
        log.info("step %d: %s", self.step, ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()))

    def _drop_scalar_rows_after(self, step: int) -> None:
        """Rewrites each ``scalars/*.csv`` (atomically) without its rows past ``step``, so a resumed run
        logs every step once; a torn last row (the process died mid-write) goes too."""
        for path in sorted((self.run_dir / "scalars").glob("*.csv")):
            text = path.read_text()
            lines = text.split("\n")
            complete, torn = lines[:-1], lines[-1]  # the text after the last newline is an unfinished row
            steps = [_scalar_row_step(line) for line in complete]
            kept = [line for line, s in zip(complete, steps) if s is not None and s <= step]
            if len(kept) != len(complete) or torn:
                atomic_write_text(path, "".join(line + "\n" for line in kept))

    def averaged_state_dict(self) -> dict[str, Any]:
        """The loss module's state dict with the EMA weights (the plain weights without an EMA)."""
        if self.ema is None:
            return self.loss_module.state_dict()
        return self.ema.module.state_dict()

    def _plot(self) -> None:
        """Redraws ``loss.png`` from the metrics CSV (the last value per step wins after a resume)."""
        path = self.run_dir / "scalars" / "loss.csv"
        if not path.exists():
            return
        points: dict[int, float] = {}
        with open(path) as f:
            for row in csv.reader(f):
                if len(row) >= 2:
                    points[int(float(row[0]))] = float(row[1])
        if not points:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        steps = sorted(points)
        fig, ax = plt.subplots(figsize=(5, 3))
        ax.plot(steps, [points[s] for s in steps])
        ax.set_xlabel("step")
        ax.set_ylabel("flow-matching loss")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        try:
            atomic_write(self.run_dir / "loss.png", lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
        finally:
            plt.close(fig)
