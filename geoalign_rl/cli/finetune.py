"""``geoalign finetune``: RL fine-tuning of a trained policy in its flow's noise space (DSRL; rerun resumes)."""

from __future__ import annotations

import argparse
from pathlib import Path

from geoalign_rl.cli.common import add_common, non_negative_int, positive_int, seed_arg

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "finetune",
        help="fine-tune a trained policy with RL on a task (DSRL: learn the flow's initial noise); rerun to resume",
        description="Keeps the policy (encoders, aligner, flow head) frozen and learns a TanhNormal policy over the "
        "flow's initial noise with TorchRL's SAC (or PPO), one action chunk per RL step. OUT holds the resumable "
        "checkpoint (checkpoints/last.pt), the noise policy (latent_policy/), a copy of the base policy, "
        "scalars.csv and evaluations on fixed seeds before and during fine-tuning (eval/results.md, success with "
        "Wilson 95% intervals). Rerunning the same command resumes; Ctrl-C (or SIGTERM) saves a checkpoint. Evaluate the "
        "result with `geoalign eval --finetuned OUT`.",
    )
    add_common(p, "ckpt", "task", "out", "preset", "seed",
               ckpt={"required": True, "help": "the base policy checkpoint directory (geoalign train's policy/)"},
               task={"required": True}, out={"required": True, "help": "run directory"},
               preset={"choices": ("cpu", "cpu_dense", "paper", "tiny"), "help": "FinetuneConfig preset (default: cpu)"},
               seed={"default": None, "help": "run seed (default: the preset's, 0)"})
    p.add_argument("--algo", choices=("sac", "ppo"), help="RL algorithm (default: sac)")
    p.add_argument("--reward", choices=("dense", "sparse", "both"),
                   help="dense: the task's normalized dense reward; sparse: success; both: dense + success bonus "
                   "(default: the preset's; cpu: sparse)")
    p.add_argument("--step-penalty", type=float, metavar="P",
                   help="subtracted from every env step's reward, so that finishing sooner pays (default: the preset's; "
                   "cpu: 0.125, with --reward sparse -1 per 8-step chunk until success)")
    p.add_argument("--transitions", type=positive_int,
                   help="total RL transitions, one chunk each (default: the preset's)")
    p.add_argument("--eval-every", type=non_negative_int,
                   help="transitions between evaluations; 0: none (default: the preset's)")
    p.add_argument("--eval-episodes", type=positive_int, help="episodes per evaluation (default: the preset's)")
    p.add_argument("--eval-seed", type=seed_arg, help="first evaluation seed (default: 1000, as geoalign ablate)")
    p.add_argument("--noise-bound", type=float, help="latent noise box [-b, b] (default: 1.5)")
    p.add_argument("--utd", type=float, help="SAC gradient steps per transition (default: the preset's)")
    p.add_argument("--gamma", type=float, help="discount per transition, i.e. per chunk (default: 0.99)")
    p.add_argument("--critics", type=positive_int,
                   help="SAC Q-networks; the target takes the min over all of them (default: the preset's; cpu: 10)")
    p.add_argument("--warmup", type=non_negative_int,
                   help="transitions of the base policy's own noise before the first update (default: the preset's)")
    p.add_argument("--lr", type=float, help="Adam learning rate of actor, critics and temperature (default: 3e-4)")
    p.add_argument("--hidden", type=positive_int,
                   help="width of the noise policy's and critics' layers (default: the preset's)")
    p.add_argument("--layers", type=positive_int, help="hidden layers of those MLPs (default: the preset's)")
    p.add_argument("--max-steps", type=positive_int, help="cap on steps per episode (default: the task's budget)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geoalign_rl.finetune.config import FinetuneConfig
    from geoalign_rl.finetune.dsrl import DSRLTrainer
    from geoalign_rl.policy.checkpoint import checkpoint_dir

    given = (("algorithm", args.algo), ("reward", args.reward), ("step_penalty", args.step_penalty),
             ("total_transitions", args.transitions),
             ("eval_every", args.eval_every), ("eval_episodes", args.eval_episodes), ("eval_seed", args.eval_seed),
             ("noise_bound", args.noise_bound), ("utd_ratio", args.utd), ("seed", args.seed),
             ("gamma", args.gamma), ("num_qvalue_nets", args.critics), ("warmup_transitions", args.warmup),
             ("lr", args.lr), ("hidden", args.hidden), ("layers", args.layers))
    config = FinetuneConfig.from_preset(args.preset, **{k: v for k, v in given if v is not None})
    overrides = {"max_episode_steps": args.max_steps} if args.max_steps else {}
    trainer = DSRLTrainer(checkpoint_dir(args.ckpt), args.out, config, task=args.task, env_overrides=overrides)
    result = trainer.train()
    out = Path(args.out)
    state = "interrupted (rerun the same command to resume)" if result["interrupted"] else "done"
    print(f"finetune {state}: {result['transitions']} of {config.total_transitions} transitions, "
          f"{result['updates']} updates; checkpoint {trainer.checkpoint_path}")
    if (out / "eval" / "results.md").is_file():
        print((out / "eval" / "results.md").read_text())
    return 130 if result["interrupted"] else 0
