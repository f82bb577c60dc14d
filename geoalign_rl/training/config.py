"""Training configuration for behaviour cloning with the flow-matching loss.

:class:`TrainConfig` is the one owner of the optimizer settings: the learning rate, the weight decay
and the GEP backbone's rate multiplier (``unfrozen_encoder``). The policy's config holds none of
them; :meth:`TrainConfig.optimizer_groups` applies them to the actor's named parameter groups.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

from geoalign_rl import keys
from geoalign_rl.config import PresetConfig, check

__all__ = ["TrainConfig"]


@dataclass
class TrainConfig(PresetConfig):
    """Optimizer, schedule, augmentation and checkpointing of one policy-training run.

    Example:
        >>> TrainConfig.from_preset("paper").batch_size
        640
        >>> TrainConfig.from_preset("cpu", steps=10).warmup_steps
        1
        >>> groups = TrainConfig.from_preset("paper").optimizer_groups(
        ...     [{"name": keys.POLICY_PARAMS, "params": []}, {"name": keys.GEP_BACKBONE_PARAMS, "params": []}])
        >>> [(g["name"], g["lr"], g["weight_decay"]) for g in groups]
        [('policy', 0.0001, 1e-05), ('gep_backbone', 5e-06, 1e-05)]
    """

    # Optimization (paper: training configuration table).
    steps: int = 2000  # optimizer steps
    batch_size: int = 32  # global batch (chunks per step)
    lr: float = 1e-4  # peak learning rate (AdamW)
    weight_decay: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_ratio: float = 0.05  # linear warm-up over this fraction of steps, then cosine to 0
    grad_clip: float = 1.0  # max global grad norm (0 disables)
    # Learning-rate multiplier of each named parameter group of the actor (keys.*_PARAMS), here the one
    # group not at lr. unfrozen_encoder variant: GEP backbone lr = lr * this. 0.05 = the paper's
    # post-training encoder lr (5e-6, Table "Geometry post-training configuration") over its policy lr (1e-4).
    encoder_lr_scale: float = 0.05
    # The keypoint object-pose readout's group (GeoAlignConfig.pose_readout="keypoints"): lr * this. Its
    # own conv trunk and spatial softmax start from scratch even when the rest of the policy is loaded
    # (train --init-from), and alone on this project's transfer_cube frames it learned at 1e-3 where the
    # loaded head is fine-tuned at 1e-4 (benchmarks/LADDER.md rung 2, "A keypoint readout").
    pose_readout_lr_scale: float = 1.0
    # The object-pose loss leaves out what a camera cannot tell of a body seen modulo a turn (a cube's
    # quaternion and its cos/sin(k yaw) with k not a multiple of 4: the task's yaw_symmetry), entries whose
    # best prediction is an average of the n yaws, no pose, and whose irreducible error only adds noise
    # to the readout's gradient. For a reader composed with a controller, which rewrites those entries
    # from the n-fold harmonic (policy.symmetric_yaw; `geoalign policy compose`). False: every entry.
    pose_mask_symmetric_yaw: bool = False
    # A keypoint readout's keypoints supervised by the task objects' true centres: object i's centre, projected
    # into each camera with the frame's calibration, is the target of keypoint i there (FlowMatchingLoss
    # keypoint_objects; loss_keypoints times this weight). The pose MLP alone left the keypoints 4-6 px
    # from plate_top's block (benchmarks/LADDER.md rung 3). 0: off.
    pose_keypoint_weight: float = 0.0
    precision: str = "float32"  # "float32" | "bfloat16" (autocast; the paper trains in BF16 on GPU)
    # Exponential moving average of the weights, exported as the policy when > 0 (0: off; the paper
    # does not say). Diffusion Policy's warm-up: decay_t = min(ema_decay, 1 - (1 + t)^-0.75).
    ema_decay: float = 0.0

    # Execution (do not change the result, up to floating-point order: a run may resume with others).
    grad_accum: int = 1  # micro-batches per optimizer step on each rank (batch_size % (world * grad_accum) == 0)
    strategy: str = "ddp"  # data parallelism under torchrun: "ddp" (replicated) | "fsdp" (FSDP2, sharded)

    # Augmentation (paper: color jitter brightness 0.3, contrast 0.4, saturation 0.5, hue 0.08).
    color_jitter: tuple[float, float, float, float] = (0.3, 0.4, 0.5, 0.08)

    # Held-out demonstrations: the last `val_episodes` successful episodes of each task are not trained
    # on; every `val_every` steps the policy's open-loop action error on them is logged
    # (scalars/val_action_error.csv: mean |sampled chunk - demonstrated chunk| in action units).
    val_episodes: int = 0
    val_every: int = 500
    # Bookkeeping.
    seed: int = 42  # paper: data seed 42
    log_every: int = 10  # steps between metric rows
    ckpt_every: int = 200  # steps between resumable checkpoints (and always at the end)

    PRESETS: ClassVar[dict] = {
        # Paper, training configuration table: 20k steps, global batch 640, lr 1e-4, AdamW wd 1e-5,
        # cosine with warm-up ratio 0.05, BF16, color jitter (0.3, 0.4, 0.5, 0.08), data seed 42.
        # The paper uses DeepSpeed ZeRO-2 on 2x H200; FSDP2 sharding plays that part here.
        "paper": dict(steps=20_000, batch_size=640, precision="bfloat16", ckpt_every=1000, log_every=50,
                      strategy="fsdp"),
        # This machine (2 CPU cores): about 25 minutes per frozen-GEP policy (the unfrozen encoder
        # takes hours). 6,000 steps of 32: 7 passes over the ALOHA suite's 26,618 frames (2,000 steps
        # left every variant at 0% on it: benchmarks/RESULTS.md).
        "cpu": dict(steps=6000, batch_size=32, lr=3e-4, ckpt_every=200),
        # Tests and the smoke path.
        "tiny": dict(steps=20, batch_size=4, lr=1e-3, ckpt_every=10, log_every=5),
    }

    def __post_init__(self) -> None:
        check(self.steps > 0, "steps", self.steps, "a positive number of steps")
        check(self.batch_size > 0, "batch_size", self.batch_size, "a positive batch size")
        check(self.lr > 0, "lr", self.lr, "a positive learning rate")
        check(self.weight_decay >= 0, "weight_decay", self.weight_decay, ">= 0")
        check(self.encoder_lr_scale > 0, "encoder_lr_scale", self.encoder_lr_scale, "a positive multiplier of lr")
        check(self.pose_readout_lr_scale > 0, "pose_readout_lr_scale", self.pose_readout_lr_scale,
              "a positive multiplier of lr")
        check(self.pose_keypoint_weight >= 0, "pose_keypoint_weight", self.pose_keypoint_weight,
              "a weight >= 0 (0: the keypoints unsupervised)")
        check(isinstance(self.pose_mask_symmetric_yaw, bool), "pose_mask_symmetric_yaw", self.pose_mask_symmetric_yaw,
              "True or False")
        check(0 <= self.warmup_ratio < 1, "warmup_ratio", self.warmup_ratio, "a fraction in [0, 1)")
        check(self.precision in ("float32", "bfloat16"), "precision", self.precision, "'float32' or 'bfloat16'")
        check(len(self.color_jitter) == 4 and all(v >= 0 for v in self.color_jitter), "color_jitter",
              self.color_jitter, "four non-negative amounts (brightness, contrast, saturation, hue)")
        check(self.grad_accum > 0, "grad_accum", self.grad_accum, "a positive number of micro-batches")
        check(self.batch_size % self.grad_accum == 0, "grad_accum", self.grad_accum,
              f"a divisor of batch_size={self.batch_size}")
        check(self.strategy in ("ddp", "fsdp"), "strategy", self.strategy, "'ddp' or 'fsdp'")
        check(0.0 <= self.ema_decay < 1.0, "ema_decay", self.ema_decay, "a decay in [0, 1) (0 disables the EMA)")
        check(self.val_episodes >= 0, "val_episodes", self.val_episodes, ">= 0 held-out episodes per task")
        check(self.val_every > 0, "val_every", self.val_every, "a positive step interval")
        check(self.ckpt_every > 0, "ckpt_every", self.ckpt_every, "a positive step interval")
        check(self.log_every > 0, "log_every", self.log_every, "a positive step interval")

    # Fields added since checkpoints were first written, with the value older code trained with: a
    # checkpoint that lacks one resumes with it.
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {"pose_readout_lr_scale": 1.0, "pose_mask_symmetric_yaw": False,
                                               "pose_keypoint_weight": 0.0}

    # Fields that a resumed run may change (world-size-like: they leave the result the same).
    EXECUTION_FIELDS: ClassVar[tuple[str, ...]] = ("grad_accum", "strategy")

    def result_dict(self) -> dict:
        """``to_dict()`` without :attr:`EXECUTION_FIELDS`: what a checkpoint must match to be resumed."""
        return {k: v for k, v in self.to_dict().items() if k not in self.EXECUTION_FIELDS}

    def lr_scale(self, group: str) -> float:
        """The multiplier of :attr:`lr` for the actor's parameter group named ``group``."""
        return {keys.GEP_BACKBONE_PARAMS: self.encoder_lr_scale,
                keys.POSE_READOUT_PARAMS: self.pose_readout_lr_scale}.get(group, 1.0)

    def optimizer_groups(self, groups: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
        """``groups`` (``GeoAlignActor.parameter_groups()``: named, without rates) with their learning
        rate (``lr * lr_scale(name)``) and weight decay: what the optimizer is given."""
        return [{**g, "lr": self.lr * self.lr_scale(g.get("name", keys.POLICY_PARAMS)),
                 "weight_decay": self.weight_decay} for g in groups]

    @property
    def warmup_steps(self) -> int:
        """Number of linear warm-up steps (at least 1)."""
        return max(1, round(self.warmup_ratio * self.steps))
