"""``geoalign train``: behaviour cloning of a policy on a demonstration store (resumable).

Under ``torchrun`` (``torchrun --nproc-per-node N -m geoalign_rl.cli train ...``) every process
trains its share of the same global batch (DDP, or FSDP2 with ``--strategy fsdp``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import INITIAL_NOISE_CHOICES, add_common, positive_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a GeoAlign policy (any variant) on demonstrations; rerun to resume",
        description="Behaviour cloning with the flow-matching loss. The run directory holds resumable "
        "checkpoints, metrics (scalars/*.csv), loss.png and, at the end, the policy checkpoint policy/. "
        "Under torchrun (torchrun --nproc-per-node N -m geoalign_rl.cli train ...) the processes share the "
        "global batch: same weights as one process, checkpoints written once and resumable at any world size.",
    )
    p.add_argument("--demos", type=Path, required=True, help="demonstration store (geoalign demos collect)")
    add_common(p, "out", "preset", "variant", "seed", out={"required": True, "help": "run directory"},
               preset={"help": "the GeoAlignConfig and TrainConfig preset: paper, cpu, or tiny (smoke runs; the tiny "
                       "policy) (default: cpu)"},
               seed={"default": None, "help": "training seed (default: the preset's, 42)"})
    p.add_argument("--steps", type=positive_int, help="optimizer steps (default: the preset's)")
    p.add_argument("--batch-size", type=positive_int, help="batch size (default: the preset's)")
    p.add_argument("--lr", type=float, help="peak learning rate (default: the preset's)")
    p.add_argument("--ema-decay", type=float, help="moving average of the weights, exported as the policy (0: off)")
    p.add_argument("--val-episodes", type=int, metavar="K",
                   help="hold out the last K demonstrations of each task; their open-loop action error is logged "
                   "every --val-every steps (scalars/val_action_error.csv)")
    p.add_argument("--val-every", type=positive_int, metavar="N", help="steps between validations (default 500)")
    p.add_argument("--horizon", type=positive_int, help="action chunk length H (default: the preset's, 16)")
    p.add_argument("--replan-every", type=positive_int,
                   help="actions executed per chunk at evaluation, stored with the policy (default: the preset's)")
    p.add_argument("--ensemble-decay", type=float,
                   help="ACT temporal ensembling at evaluation (query every step), stored with the policy")
    p.add_argument("--absolute-actions", action="store_true",
                   help="predict absolute joint targets on every action dim (default for ALOHA: the paper's relative "
                   "arm-joint deltas and absolute grippers)")
    p.add_argument("--state-dropout", type=float, metavar="P",
                   help="probability of replacing the head's state token by a learned mask token in training, so the "
                   "policy cannot lean on its joint state alone (GR00T N1.6; paper preset 0.8, cpu preset 0)")
    p.add_argument("--head-width", type=positive_int, metavar="D",
                   help="token width of the flow head's DiT, a multiple of its heads (default: the preset's; cpu 64)")
    p.add_argument("--head-depth", type=positive_int, metavar="N",
                   help="DiT blocks of the flow head; the odd ones self-attend (default: the preset's; cpu 4)")
    p.add_argument("--cameras", nargs="+", metavar="NAME",
                   help="the store's cameras the policy reads, in this order (default: all of them)")
    p.add_argument("--no-images", action="store_true",
                   help="read no camera of the store: a state-only policy (--variant rgb_only), e.g. the oracle "
                   "controller of a store collected with cameras and --oracle")
    p.add_argument("--object-pose-readout", action="store_true",
                   help="a store collected with cameras and --oracle (ALOHA, ManiSkill): read the robot's own state "
                   "only and predict the "
                   "objects' poses from the images (an auxiliary loss), feeding the prediction to the action head as "
                   "the oracle policy is fed the true poses; the policy needs no privileged input at evaluation")
    p.add_argument("--pose-readout", metavar="KIND",
                   help="with --object-pose-readout: what the readout reads, 'tokens' (the semantic tokens, default) or "
                   "'keypoints' (spatial-softmax keypoints of the images on its own conv trunk, finer positions)")
    p.add_argument("--pose-keypoint-rays", action="store_true", default=None,
                   help="with --pose-readout keypoints: the readout's MLP also reads each keypoint as a world ray (its "
                   "camera's centre and direction, from the per-frame calibration the store and the env serve), so a wrist "
                   "camera's keypoints say where a thing is in the world as the arm moves")
    p.add_argument("--pose-readout-lr-scale", type=float, metavar="X",
                   help="with --pose-readout keypoints: the readout learns at --lr times this (default 1), e.g. a "
                   "fresh readout on a policy loaded with --init-from")
    p.add_argument("--pose-mask-symmetric-yaw", action="store_true", default=None,
                   help="with --object-pose-readout on an ALOHA task with a body seen modulo a turn (the plate tasks' "
                   "block): its loss leaves out the entries no image can tell (the quaternion, cos/sin of 1 and 2 yaw), "
                   "which `geoalign policy compose` rewrites from the 4-fold harmonic; for a reader composed with a "
                   "controller")
    p.add_argument("--pose-keypoint-weight", type=float, metavar="W",
                   help="with --pose-readout keypoints on an ALOHA store with camera calibrations: keypoint i of each "
                   "view is pulled to task object i's true centre projected there (loss_keypoints times W; default 0, off)")
    p.add_argument("--no-head-images", action="store_true",
                   help="with --pose-readout keypoints and --variant rgb_only: the action head reads no image token, "
                   "only the instruction, the joint state and the readout's poses (perception, then control; "
                   "train it with --pose-teacher 1 as a state-only policy on the true poses)")
    p.add_argument("--pose-teacher", type=float, metavar="P",
                   help="with --object-pose-readout: the share of training samples whose action head reads the true "
                   "poses (plus --pose-teacher-noise) instead of the readout's prediction (default 0)")
    p.add_argument("--pose-teacher-noise", type=float, metavar="STD",
                   help="std of the Gaussian noise added to the true poses of --pose-teacher, in the readout's "
                   "normalized units (default 0)")
    p.add_argument("--pose-demos", type=Path, nargs="+", metavar="STORE",
                   help="with --object-pose-readout: stores of the policy's own rollouts (geoalign demos rollouts); "
                   "a share --pose-share of each batch comes from each and trains the readout only (DAgger)")
    p.add_argument("--pose-share", type=float, nargs="+", default=0.0, metavar="F",
                   help="share of each batch drawn from each --pose-demos store, one per store, in (0, 1)")
    p.add_argument("--init-from", type=Path, metavar="POLICY",
                   help="start from this policy's weights (a policy/ directory of a run with the same policy settings; "
                   "with another --pose-readout, every weight but the readout's, which starts fresh; where only one "
                   "of the two has --no-head-images, its object-pose readout only)")
    p.add_argument("--initial-noise", choices=INITIAL_NOISE_CHOICES,
                   help="where the flow sampler starts at evaluation (default: gaussian, the paper's)")
    p.add_argument("--ckpt-every", type=positive_int, metavar="N",
                   help="optimizer steps between resumable checkpoints (default: the preset's)")
    p.add_argument("--gep-checkpoint", type=str, help="post-trained GEP weights (geoalign geometry train)")
    p.add_argument("--gep-base-checkpoint", type=str, help="GEP weights before post-training (no_post_training)")
    p.add_argument("--feature-cache", type=Path, help="GEP feature cache of the same store (geoalign geometry cache)")
    p.add_argument("--strategy", choices=("ddp", "fsdp"),
                   help="data parallelism under torchrun: ddp (replicated) or fsdp (FSDP2, sharded); "
                   "default: the preset's (fsdp for paper, ddp otherwise)")
    p.add_argument("--grad-accum", type=positive_int, help="micro-batches per optimizer step on each rank (default 1)")
    p.add_argument("--precision", choices=("float32", "bfloat16"), help="default: the preset's (bfloat16 for paper)")
    p.add_argument("--device", choices=("auto", "cuda", "cpu"), default="auto",
                   help="under torchrun: one GPU per process with NCCL (auto, when CUDA is available) or CPU with "
                   "gloo; without torchrun, cuda trains on one GPU (auto keeps the default path)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.config import ConfigError
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy
    from geoalign_rl.training.config import TrainConfig
    from geoalign_rl.training.distributed import destroy_distributed, init_distributed, launched_by_torchrun

    given = (("steps", args.steps), ("batch_size", args.batch_size), ("seed", args.seed), ("strategy", args.strategy),
             ("grad_accum", args.grad_accum), ("precision", args.precision), ("ckpt_every", args.ckpt_every),
             ("lr", args.lr), ("ema_decay", args.ema_decay), ("val_episodes", args.val_episodes),
             ("val_every", args.val_every), ("pose_readout_lr_scale", args.pose_readout_lr_scale),
             ("pose_mask_symmetric_yaw", args.pose_mask_symmetric_yaw),
             ("pose_keypoint_weight", args.pose_keypoint_weight))
    train_config = TrainConfig.from_preset(args.preset, **{k: v for k, v in given if v is not None})
    policy_overrides = {k: v for k, v in (("gep_checkpoint", args.gep_checkpoint),
                                          ("gep_base_checkpoint", args.gep_base_checkpoint),
                                          ("horizon", args.horizon), ("replan_every", args.replan_every),
                                          ("ensemble_decay", args.ensemble_decay),
                                          ("initial_noise", args.initial_noise),
                                          ("pose_readout", args.pose_readout),
                                          ("pose_keypoint_rays", args.pose_keypoint_rays),
                                          ("pose_teacher_prob", args.pose_teacher),
                                          ("pose_teacher_noise", args.pose_teacher_noise)) if v is not None}
    if args.no_images and args.cameras:
        raise ConfigError(f"--cameras {' '.join(args.cameras)} and --no-images contradict each other: give one")
    if args.no_images or args.cameras:
        policy_overrides["camera_names"] = () if args.no_images else tuple(args.cameras)
    if args.no_head_images:
        policy_overrides["head_reads_images"] = False
    if args.absolute_actions:
        policy_overrides["processor"] = {"relative_action_dims": ()}
    head = {k: v for k, v in (("state_dropout", args.state_dropout), ("width", args.head_width),
                              ("depth", args.head_depth)) if v is not None}
    if head:
        policy_overrides["head"] = head  # merged into the preset's head
    # --preset names a preset of both configs (GeoAlignConfig and TrainConfig have the same preset names).
    policy_config = policy_config_for_store(args.demos, args.preset, args.variant,
                                            object_pose_readout=args.object_pose_readout, **policy_overrides)
    ctx = init_distributed(args.device) if launched_by_torchrun() or args.device != "auto" else None
    try:
        policy_dir = train_policy(args.demos, args.out, policy_config=policy_config, train_config=train_config,
                                  feature_cache=args.feature_cache, distributed=ctx, pose_demos=args.pose_demos,
                                  pose_share=args.pose_share, init_from=args.init_from)
    finally:
        destroy_distributed()
    if ctx is None or ctx.is_main:
        print(f"policy checkpoint: {policy_dir}")
        print(f"loss curve: {Path(args.out) / 'loss.png'}")
    return 0
