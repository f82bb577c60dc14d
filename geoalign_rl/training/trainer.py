"""The resumable training loop for a TorchRL ``LossModule``.

A run lives in one directory::

    run_dir/
      checkpoints/last.pt     resumable state (weights, optimizer, schedule, RNG states, step)
      scalars/*.csv           TorchRL CSVLogger metrics (loss, lr, samples/s)
      loss.png                the loss curve, redrawn at every checkpoint

Resuming is exact: the checkpoint holds the global torch RNG (flow noise, flow time, dropout,
augmentation) and the data generator, so an interrupted run that resumes from ``last.pt`` reaches
the same weights as an uninterrupted one with the same seed. Checkpoints are written atomically
(temporary file + ``os.replace``), at every ``ckpt_every`` steps, at the end, and when the run is
interrupted with Ctrl-C.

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

import contextlib
import csv
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from geoalign_rl.progress import get_logger, progress
from geoalign_rl.training.config import TrainConfig

__all__ = ["Trainer", "cosine_with_warmup", "load_train_state"]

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


def _atomic_save(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_train_state(path: str | os.PathLike) -> dict[str, Any]:
    """Loads a training checkpoint safely (``weights_only=True``)."""
    return torch.load(path, map_location="cpu", weights_only=True)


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
    ) -> None:
        self.loss_module = loss_module
        self.sample = sample
        self.config = config
        self.run_dir = Path(run_dir)
        self.transform = transform
        self.show_progress = show_progress
        if param_groups is None:
            param_groups = [{"params": [p for p in loss_module.parameters() if p.requires_grad]}]
        if not any(len(list(g["params"])) for g in param_groups):
            raise ValueError("the loss module has no trainable parameters")
        self.optimizer = torch.optim.AdamW(
            param_groups, lr=config.lr, weight_decay=config.weight_decay, betas=tuple(config.betas)
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: cosine_with_warmup(s, config.steps, config.warmup_steps)
        )
        self.data_rng = torch.Generator().manual_seed(config.seed)
        self.step = 0

    # -- checkpoints ------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoints" / "last.pt"

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "model": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "data_rng": self.data_rng.get_state(),
            "config": json.dumps(self.config.to_dict()),
        }

    def save(self) -> Path:
        _atomic_save(self.state_dict(), self.checkpoint_path)
        return self.checkpoint_path

    def resume(self) -> bool:
        """Loads ``checkpoints/last.pt`` if present; refuses one written with another config."""
        if not self.checkpoint_path.exists():
            return False
        state = load_train_state(self.checkpoint_path)
        saved = json.loads(state["config"])
        if saved != self.config.to_dict():
            diff = sorted(k for k in saved if saved[k] != self.config.to_dict().get(k))
            raise ValueError(
                f"{self.checkpoint_path} was written with a different TrainConfig (fields {diff}); "
                "use another run directory or the same settings"
            )
        self.loss_module.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.data_rng.set_state(state["data_rng"])
        self.step = int(state["step"])
        log.info("resumed %s at step %d", self.checkpoint_path, self.step)
        return True

    # -- the loop ---------------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        """Runs until ``config.steps``; returns the final step, loss and wall time."""
        from torchrl.record.loggers.csv import CSVLogger

        torch.manual_seed(self.config.seed)
        self.resume()
        logger = CSVLogger(exp_name=".", log_dir=str(self.run_dir))
        autocast = (
            torch.autocast("cuda" if torch.cuda.is_available() else "cpu", dtype=torch.bfloat16)
            if self.config.precision == "bfloat16"
            else contextlib.nullcontext()
        )
        bar = progress(
            total=self.config.steps, initial=self.step, desc="train", enabled=self.show_progress
        )
        last_loss, t0, seen = float("nan"), time.perf_counter(), 0
        self.loss_module.train()
        try:
            while self.step < self.config.steps:
                batch = self.sample(self.data_rng, self.config.batch_size)
                if self.transform is not None:
                    batch = self.transform(batch, self.data_rng)
                with autocast:
                    out = self.loss_module(batch)
                    loss = sum(v for k, v in out.items() if k.startswith("loss_"))
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.config.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(
                        [p for g in self.optimizer.param_groups for p in g["params"]], self.config.grad_clip
                    )
                self.optimizer.step()
                self.scheduler.step()
                self.step += 1
                seen += self.config.batch_size
                last_loss = float(loss.detach())
                if not math.isfinite(last_loss):
                    raise FloatingPointError(f"loss is {last_loss} at step {self.step}")
                if self.step % self.config.log_every == 0 or self.step == self.config.steps:
                    rate = seen / max(1e-9, time.perf_counter() - t0)
                    logger.log_scalar("loss", last_loss, step=self.step)
                    logger.log_scalar("lr", self.scheduler.get_last_lr()[0], step=self.step)
                    logger.log_scalar("samples_per_s", rate, step=self.step)
                    bar.set_postfix(loss=f"{last_loss:.4f}", samples_s=f"{rate:.1f}")
                bar.update(1)
                if self.step % self.config.ckpt_every == 0 or self.step == self.config.steps:
                    self.save()
                    self._plot()
        except KeyboardInterrupt:
            self.save()
            log.warning("interrupted: saved step %d to %s; rerun the same command to resume",
                        self.step, self.checkpoint_path)
            raise
        finally:
            bar.close()
        return {"step": self.step, "loss": last_loss, "wall_s": time.perf_counter() - t0}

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
        tmp = self.run_dir / ".loss.png.tmp.png"
        fig.savefig(tmp, dpi=100)
        plt.close(fig)
        os.replace(tmp, self.run_dir / "loss.png")
