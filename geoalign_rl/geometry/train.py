"""Robot-domain post-training of Depth Anything V2-Small with the SiLog loss, and its evaluation.

Paper, Table "Geometry post-training configuration": AdamW (weight decay 0.01, betas 0.9/0.999),
learning rate 5e-6 for the encoder side (ViT + reassembly) and 5e-5 for the depth layers, cosine
schedule, SiLog with lambda 0.5 on valid pixels (0.001-20 m), 518x518 lower-bound resize and crop,
random horizontal flip with p = 0.5, seed 42, 8 epochs at batch 32.

A run directory holds::

    RUN/
      config.json        the PostTrainConfig
      before.pth         the starting weights, official layout (the "w/o post-training" ablation)
      post_trained.pth   the latest weights, official layout (load_depth_anything_v2 reads it)
      train_state.pt     weights + optimizer + scheduler + step, for resuming (weights_only-safe)
      log.jsonl          one JSON line per logged step / validation

Training runs on CUDA when torch sees a GPU, else on the CPU. Checkpoints are written atomically every ``ckpt_interval`` steps, at each validation, at the end
and on Ctrl-C, so an interruption loses at most the last interval (a kill, the steps since the last
checkpoint); running again with the same ``RUN`` resumes from ``train_state.pt``. The data order and
flips depend only on ``seed``, the epoch and the step, and the model has no dropout, so a resumed run
sees the same batches and ends with the same weights as an uninterrupted one, bit for bit on the
CPU; ``log.jsonl`` loses the records a killed run wrote after its last checkpoint (they are logged
again).

Example:
    >>> cfg = PostTrainConfig.from_preset("paper")
    >>> cfg.epochs, cfg.batch_size, cfg.lr_encoder, cfg.lr_depth
    (8, 32, 5e-06, 5e-05)
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from geoalign_rl.atomic import atomic_torch_save, atomic_write_text
from geoalign_rl.config import PresetConfig, check
from geoalign_rl.geometry.dataset import RGBDDataset
from geoalign_rl.geometry.losses import silog_loss, valid_mask
from geoalign_rl.geometry.metrics import MetricAccumulator
from geoalign_rl.models.depth_anything_v2 import DepthAnythingV2, load_depth_anything_v2, save_state_dict
from geoalign_rl.models.precision import PRECISIONS, autocast_context
from geoalign_rl.models.preprocess import preprocess_depth, preprocess_images
from geoalign_rl.progress import get_logger, progress

__all__ = ["PostTrainConfig", "post_train", "evaluate", "load_batch", "load_classes", "constant_baseline", "default_device"]

log = get_logger(__name__)


@dataclass
class PostTrainConfig(PresetConfig):
    """Geometry post-training (paper values in the ``paper`` preset)."""

    # Input size after the lower-bound resize and crop (multiple of 14).
    image_size: int = 518
    # Schedule.
    epochs: int = 8
    batch_size: int = 32
    # Optimizer: AdamW with two learning rates.
    lr_encoder: float = 5e-6  # ViT + reassembly ("encoder-side feature extractor")
    lr_depth: float = 5e-5  # fusion + output layers ("depth prediction layers")
    weight_decay: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.999
    # Loss: SiLog lambda and the valid ground-truth range in metres.
    silog_lambda: float = 0.5
    min_depth: float = 0.001
    max_depth: float = 20.0
    # Augmentation.
    hflip_prob: float = 0.5
    seed: int = 42
    # Numerics: "float32", "bfloat16" (autocast) or "auto" (bf16 only on CUDA / AMX CPUs).
    precision: str = "float32"
    # Book-keeping (in optimizer steps): log, validate on the val split, checkpoint.
    log_interval: int = 10
    val_interval: int = 200
    ckpt_interval: int = 50

    PRESETS: ClassVar[dict] = {
        # Paper, Table "Geometry post-training configuration".
        "paper": {"image_size": 518, "epochs": 8, "batch_size": 32, "lr_encoder": 5e-6, "lr_depth": 5e-5, "val_interval": 2000, "ckpt_interval": 500},
        # CPU: 112x112 crops, a few epochs of a few hundred rendered frames, minutes here. The rates
        # keep the paper's 1:10 encoder:depth ratio but are 20x higher, since the start is random
        # (no official weights here) and the run is ~1000x shorter.
        "cpu": {"image_size": 112, "epochs": 6, "batch_size": 8, "lr_encoder": 1e-4, "lr_depth": 1e-3,
                "precision": "auto", "log_interval": 5, "val_interval": 50, "ckpt_interval": 25},
        # Tests and smoke runs (the ablation's tiny preset): the cpu settings for one epoch of 28x28 crops.
        "tiny": {"image_size": 28, "epochs": 1, "batch_size": 8, "lr_encoder": 1e-4, "lr_depth": 1e-3,
                 "precision": "auto", "log_interval": 5, "val_interval": 50, "ckpt_interval": 25},
    }  # fmt: skip

    def __post_init__(self):
        check(self.image_size > 0 and self.image_size % 14 == 0, "image_size", self.image_size, "a positive multiple of 14")
        check(self.epochs >= 1, "epochs", self.epochs, "at least 1")
        check(self.batch_size >= 1, "batch_size", self.batch_size, "at least 1")
        check(self.lr_encoder >= 0 and self.lr_depth > 0, "lr_encoder/lr_depth", (self.lr_encoder, self.lr_depth), "non-negative / positive rates")
        check(0 <= self.silog_lambda <= 1, "silog_lambda", self.silog_lambda, "a value in [0, 1]")
        check(0 < self.min_depth < self.max_depth, "min_depth/max_depth", (self.min_depth, self.max_depth), "0 < min_depth < max_depth")
        check(0 <= self.hflip_prob <= 1, "hflip_prob", self.hflip_prob, "a probability in [0, 1]")
        check(self.precision in PRECISIONS, "precision", self.precision, f"one of {PRECISIONS}")
        for name in ("log_interval", "val_interval", "ckpt_interval"):
            check(getattr(self, name) >= 1, name, getattr(self, name), "at least 1 step")


def load_batch(ds: RGBDDataset, idx: np.ndarray, size: int, flip: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames ``idx`` -> (ImageNet-normalised images ``[B, 3, S, S]``, GT depth ``[B, S, S]`` metres)."""
    idx = np.sort(np.asarray(idx))  # memmap reads in order
    rgb = torch.from_numpy(np.ascontiguousarray(ds.rgb[idx])).permute(0, 3, 1, 2)  # [B, 3, H, W] uint8
    depth = torch.from_numpy(np.ascontiguousarray(ds.depth[idx]))  # [B, H, W]
    images, depth = preprocess_images(rgb, size), preprocess_depth(depth, size)
    if flip is not None and flip.any():
        f = torch.from_numpy(np.asarray(flip, bool))
        images[f] = images[f].flip(-1)
        depth[f] = depth[f].flip(-1)
    return images, depth


def _optimizer(model: DepthAnythingV2, cfg: PostTrainConfig) -> torch.optim.AdamW:
    groups = model.parameter_groups()
    return torch.optim.AdamW(
        [{"params": groups["encoder"], "lr": cfg.lr_encoder}, {"params": groups["depth"], "lr": cfg.lr_depth}],
        betas=(cfg.beta1, cfg.beta2),
        weight_decay=cfg.weight_decay,
    )


def _cosine(total_steps: int):
    return lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / total_steps))


def default_device() -> torch.device:
    """CUDA when torch sees a GPU, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def load_classes(ds: RGBDDataset, idx: np.ndarray, size: int) -> torch.Tensor:
    """Pixel classes of frames ``idx`` ``[B, S, S]`` uint8, resized and cropped like :func:`load_batch`'s depth."""
    if ds.classes is None:
        raise ValueError(f"{str(ds.path)!r} has no pixel classes: expected a store rendered with classes.npy")
    idx = np.sort(np.asarray(idx))  # the order of load_batch
    classes = torch.from_numpy(np.ascontiguousarray(ds.classes[idx])).float()  # [B, H, W]
    return preprocess_depth(classes, size).round().to(torch.uint8)  # nearest: class values survive


def _split_metrics(ds: RGBDDataset, split: str, image_size: int, batch_size: int, predict, by_class: bool) -> dict:
    """Metrics of ``predict(images) -> depth [B, S, S]`` on ``split``: all valid pixels, and with
    ``by_class`` (and pixel classes in ``ds``) each class's valid pixels under ``"by_class"``."""
    frames = ds.frames(split)
    if frames.size == 0:
        raise ValueError(f"split {split!r} of {str(ds.path)!r} has no frames: render more episodes (val/test get 5% each)")
    acc = MetricAccumulator()
    per_class = {name: MetricAccumulator() for name in ds.pixel_classes} if by_class else {}
    for start in range(0, frames.size, batch_size):
        idx = frames[start : start + batch_size]
        images, depth = load_batch(ds, idx, image_size)
        pred = predict(images)  # [B, S, S] float, CPU
        acc.update(pred, depth)
        if per_class:
            classes = load_classes(ds, idx, image_size)  # [B, S, S]
            for c, class_acc in enumerate(per_class.values()):
                class_acc.update(pred, torch.where(classes == c, depth, torch.zeros_like(depth)))  # others invalid
    out = acc.compute()
    out["images"] = acc.images
    if per_class:  # a class counts the images with valid pixels of it
        out["by_class"] = {name: {**a.compute(), "images": a.images} for name, a in per_class.items() if a.images}
    return out


@torch.no_grad()
def evaluate(model: DepthAnythingV2, ds: RGBDDataset, split: str = "test", image_size: int = 518, batch_size: int = 8,
             precision: str = "float32", by_class: bool = False) -> dict:
    """The paper's metrics table on ``split`` (per image on valid pixels, then averaged), on the model's device.

    With ``by_class`` (and a store with pixel classes) the table of each pixel class is under
    ``"by_class"``: ``{class: metrics + "images"}`` for the classes some image of the split has.
    """
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device

    def predict(images: torch.Tensor) -> torch.Tensor:
        with autocast_context(precision, device):
            return model(images.to(device)).float().cpu()

    try:
        return _split_metrics(ds, split, image_size, batch_size, predict, by_class)
    finally:
        model.train(was_training)


def constant_baseline(ds: RGBDDataset, split: str = "test", image_size: int = 518, batch_size: int = 32, by_class: bool = False) -> dict:
    """Metrics of predicting the median valid training depth everywhere (a floor any model must beat)."""
    train = ds.frames("train")
    sample = np.asarray(ds.depth[np.sort(train)[:: max(1, train.size // 64)]])
    median = float(np.median(sample[(sample >= 0.001) & (sample <= 20)]))
    return _split_metrics(ds, split, image_size, batch_size,
                          lambda images: torch.full((images.shape[0], *images.shape[2:]), median), by_class)


def _truncate_log(path: Path, step: int) -> None:
    """Drops the records of ``path`` (log.jsonl) after ``step``, so a resumed run's log reads like an uninterrupted one's."""
    if not path.is_file():
        return
    lines = path.read_text().splitlines(keepends=True)
    kept = []
    for line in lines:
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (ValueError, KeyError, TypeError):  # a line cut by the kill
            continue
    if len(kept) != len(lines):
        atomic_write_text(path, "".join(kept))


def post_train(cfg: PostTrainConfig, data: str | os.PathLike, run_dir: str | os.PathLike, init: str | os.PathLike | None = None) -> Path:
    """Post-trains on ``data``'s train split into ``run_dir`` (resuming if it holds a ``train_state.pt``).

    Args:
        cfg: the training configuration.
        data: a ``geoalign-rgbd/1`` dataset directory.
        run_dir: the run directory (see the module docstring).
        init: official-layout starting weights (``depth_anything_v2_vits.pth``); ``None`` = random
            init seeded by ``cfg.seed``.

    Returns:
        The path of ``post_trained.pth``.
    """
    ds = RGBDDataset(data)
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    state_path = run / "train_state.pt"
    torch.manual_seed(cfg.seed)
    model = load_depth_anything_v2(init, max_depth=cfg.max_depth)
    device = default_device()
    train_frames = ds.frames("train")
    if train_frames.size < cfg.batch_size:
        raise ValueError(f"{str(ds.path)!r} has {train_frames.size} training frames: expected at least batch_size={cfg.batch_size}")
    steps_per_epoch = train_frames.size // cfg.batch_size
    total = steps_per_epoch * cfg.epochs
    opt = _optimizer(model, cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _cosine(total))
    step = 0
    if state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        if state["config"] != cfg.to_dict():
            raise ValueError(f"{str(state_path)!r} was written with a different config: use a new run directory (or the same flags)")
        model.load_state_dict(state["model"], strict=True)
        model.to(device)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step = int(state["step"])
        log.info("resuming %s at step %d/%d", run, step, total)
    else:
        save_state_dict(model, run / "before.pth")
        model.to(device)
        atomic_write_text(run / "config.json", json.dumps({**cfg.to_dict(), "data": str(data), "init": None if init is None else str(init)}, indent=1))

    def checkpoint() -> None:
        atomic_torch_save(state_path, {"model": model.state_dict(), "optimizer": opt.state_dict(),
                                       "scheduler": sched.state_dict(), "step": step, "config": cfg.to_dict()})
        save_state_dict(model, run / "post_trained.pth")

    _truncate_log(run / "log.jsonl", step)  # a killed run logged steps after its last checkpoint: they run again
    logf = open(run / "log.jsonl", "a")
    model.train()
    bar = progress(total=total, desc="post-train", initial=step)
    t0 = time.perf_counter()
    try:
        while step < total:
            epoch, k = divmod(step, steps_per_epoch)
            order = np.random.default_rng([cfg.seed, epoch]).permutation(train_frames)
            idx = order[k * cfg.batch_size : (k + 1) * cfg.batch_size]
            flip = np.random.default_rng([cfg.seed, 1_000_003, step]).random(idx.size) < cfg.hflip_prob
            images, depth = load_batch(ds, idx, cfg.image_size, flip)
            images, depth = images.to(device), depth.to(device)
            mask = valid_mask(depth, cfg.min_depth, cfg.max_depth)
            if not mask.any():
                step += 1
                sched.step()
                continue
            with autocast_context(cfg.precision, device):
                pred = model(images)  # [B, S, S]
            loss = silog_loss(pred.float(), depth, mask, lam=cfg.silog_lambda)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}", epoch=epoch)
            if step % cfg.log_interval == 0 or step == total:
                rec = {"step": step, "epoch": epoch, "loss": loss.item(), "lr_encoder": opt.param_groups[0]["lr"], "lr_depth": opt.param_groups[1]["lr"], "seconds": time.perf_counter() - t0}
                logf.write(json.dumps(rec) + "\n")
                logf.flush()
            if step % cfg.val_interval == 0 or step == total:
                if ds.frames("val").size:
                    m = evaluate(model, ds, "val", cfg.image_size, cfg.batch_size, cfg.precision)
                    logf.write(json.dumps({"step": step, "val": m}) + "\n")
                    logf.flush()
                    log.info("step %d val abs_rel %.4f delta1 %.4f silog %.4f", step, m["abs_rel"], m["delta1"], m["silog"])
                checkpoint()
            elif step % cfg.ckpt_interval == 0:
                checkpoint()
    except KeyboardInterrupt:
        checkpoint()
        log.info("interrupted at step %d: checkpoint written, run again to resume", step)
        raise
    finally:
        bar.close()
        logf.close()
    return run / "post_trained.pth"  # the last step validated and checkpointed
