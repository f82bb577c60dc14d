"""``FinetuneConfig``: RL fine-tuning of a trained GeoAlign policy in its flow's noise space (DSRL).

Example:
    >>> cfg = FinetuneConfig.from_preset("cpu")
    >>> cfg.algorithm, cfg.reward, cfg.step_penalty, cfg.noise_bound
    ('sac', 'sparse', 0.125, 1.5)
    >>> FinetuneConfig.from_preset("cpu_dense").reward
    'dense'
    >>> FinetuneConfig.from_preset("tiny").total_transitions
    24
    >>> FinetuneConfig(reward="shaped")
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: FinetuneConfig.reward='shaped' is invalid: expected one of ('dense', 'sparse', 'both')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geoalign_rl.config import PresetConfig, check

__all__ = ["FinetuneConfig", "ALGORITHMS", "REWARDS"]

ALGORITHMS = ("sac", "ppo")
REWARDS = ("dense", "sparse", "both")


@dataclass
class FinetuneConfig(PresetConfig):
    """What a fine-tuning run learns, from which reward, for how long.

    Steps are counted in noise-env *transitions*: one transition executes one action chunk
    (``execute_steps`` env steps, fewer when the episode ends inside it).
    """

    # Method.
    algorithm: str = "sac"  # sac (off-policy, replay buffer; the DSRL default) | ppo (on-policy, GAE)
    reward: str = "dense"  # dense: the task's normalized dense reward | sparse: 1 on success steps | both: dense + success_bonus
    success_bonus: float = 1.0  # added to the dense reward on success steps when reward="both"
    # A time cost subtracted from every env step's reward. Where success ends the episode (ManiSkill, ALOHA),
    # a reward that is never negative pays the policy for *not* finishing: a failing episode collects more
    # dense reward than a quick success, and SAC's entropy bonus (alpha * entropy per transition) is a
    # survival reward of its own. With "sparse" and a penalty, the return is minus the time to success.
    step_penalty: float = 0.0
    # Noise action space.
    noise_bound: float = 1.5  # the latent noise is squashed (tanh) to [-noise_bound, noise_bound] per dimension
    execute_steps: int | None = None  # actions executed per chunk; None: the base policy's replan_every
    # Noise policy and critics (MLPs on the latent observation).
    hidden: int = 256  # width of every hidden layer
    layers: int = 2  # hidden layers
    layer_norm: bool = True  # LayerNorm after every hidden linear layer
    # SAC.
    lr: float = 3e-4  # Adam learning rate of actor, critics and temperature
    gamma: float = 0.99  # discount per transition (per chunk)
    tau: float = 0.005  # target-network soft update rate
    alpha_init: float = 1.0  # initial entropy temperature
    target_entropy: float | None = None  # None: SAC's default -dim(latent action)
    num_qvalue_nets: int = 2  # twin critics (min over them in the target)
    buffer_size: int = 100_000  # replay buffer capacity in transitions (LazyTensorStorage in memory)
    batch_size: int = 256  # transitions per gradient step
    utd_ratio: float = 1.0  # gradient steps per collected transition
    warmup_transitions: int = 256  # transitions of the base policy's own N(0, I) noise (clipped) before updates start
    save_buffer: bool = True  # keep the replay buffer in checkpoints (exact off-policy resume; larger files)
    # PPO (algorithm="ppo").
    ppo_epochs: int = 4  # passes over each collected batch
    ppo_minibatch: int = 64  # transitions per PPO gradient step
    clip_epsilon: float = 0.2  # PPO ratio clip
    gae_lambda: float = 0.95  # GAE lambda
    entropy_coef: float = 1e-3  # PPO entropy bonus
    max_grad_norm: float = 1.0  # PPO gradient-norm clip
    # Schedule.
    frames_per_batch: int = 16  # transitions per collector batch (SAC updates after every batch)
    total_transitions: int = 20_000  # transitions collected in the whole run
    eval_every: int = 2_000  # transitions between evaluations (0: no evaluations during training)
    eval_episodes: int = 20  # episodes per evaluation, seeds eval_seed .. eval_seed + eval_episodes - 1
    eval_seed: int = 1000  # first evaluation seed (the same seeds at every evaluation)
    ckpt_every: int = 500  # transitions between checkpoints
    seed: int = 0  # torch seed of the run and first training-episode seed

    PRESETS: ClassVar[dict] = {
        # DSRL's released SAC settings (github.com/ajwagen/dsrl, cfg/robomimic/dsrl_can.yaml): lr 3e-4,
        # tau 0.005, batch 256, UTD 20, 3 layers of 2048 with LayerNorm, discount 0.99, noise bound
        # ("action_magnitude") 1.5, 2 critics, target entropy 0, 1501 warm-up steps of the base
        # policy, evaluation every 3000 steps on 200 episodes. Buffer size, total transitions and the
        # checkpoint interval are this project's choices (not in that file).
        "paper": {
            "hidden": 2048, "layers": 3, "utd_ratio": 20.0, "target_entropy": 0.0, "buffer_size": 1_000_000,
            "warmup_transitions": 1501, "eval_every": 3000, "eval_episodes": 200, "total_transitions": 1_000_000,
            "ckpt_every": 10_000,
        },
        # This machine (2 CPU cores): small nets and a few thousand chunks. The recipe that beat a base under
        # its zero-noise sampling on held-out seeds (benchmarks/FINETUNE.md, session 21: PushCube, state-only
        # base, 58% -> 86%, 36 min; the same base with Gaussian noise scores 84%, and a base weak under both
        # samplings went 36% / 30% -> 52%, intervals overlapping: no gain beyond sampling is shown yet):
        # the success as the reward with a time cost of 1 per 8-step chunk (step_penalty 0.125), so that a
        # quick success is worth most; 10 critics (the target's min over them), UTD 8 and 500 warm-up chunks
        # (DSRL uses 1501 warm-up steps and UTD 20-30); evaluations on 50 episodes every 1000 chunks.
        # The noise has H * A dims (112 for H=16, A=7): with alpha 1 and SAC's default target -dim, the
        # entropy bonus (~alpha * 120 per chunk) dwarfs chunk rewards and Q-losses reached 2e4 in the first
        # 240 transitions on PushCube; a small alpha and DSRL's target 0 fix that.
        "cpu": {"hidden": 256, "layers": 2, "utd_ratio": 8.0, "buffer_size": 50_000, "batch_size": 128,
                "alpha_init": 0.01, "target_entropy": 0.0, "reward": "sparse", "step_penalty": 0.125,
                "num_qvalue_nets": 10, "warmup_transitions": 500, "total_transitions": 4000, "eval_every": 1000,
                "eval_episodes": 50, "ckpt_every": 100},
        # The cpu preset before session 21 (the runs of benchmarks/FINETUNE.md until then): the dense reward,
        # 2 critics, UTD 2. Kept to reproduce them; where success ends the episode it pays the policy for
        # not finishing (FINETUNE.md, "Why the dense reward could not work").
        "cpu_dense": {"hidden": 256, "layers": 2, "utd_ratio": 2.0, "buffer_size": 50_000, "batch_size": 128,
                      "alpha_init": 0.01, "target_entropy": 0.0,
                      "warmup_transitions": 128, "total_transitions": 3000, "eval_every": 500, "eval_episodes": 20,
                      "ckpt_every": 100},
        # Tests: a handful of updates.
        "tiny": {"hidden": 16, "layers": 1, "utd_ratio": 1.0, "buffer_size": 256, "batch_size": 8,
                 "warmup_transitions": 8, "frames_per_batch": 4, "total_transitions": 24, "eval_every": 0,
                 "eval_episodes": 2, "ckpt_every": 8, "ppo_minibatch": 4, "ppo_epochs": 2},
    }

    def __post_init__(self):
        check(self.algorithm in ALGORITHMS, "algorithm", self.algorithm, f"one of {ALGORITHMS}")
        check(self.reward in REWARDS, "reward", self.reward, f"one of {REWARDS}")
        check(self.step_penalty >= 0, "step_penalty", self.step_penalty, ">= 0")
        check(self.noise_bound > 0, "noise_bound", self.noise_bound, "> 0")
        check(self.execute_steps is None or self.execute_steps >= 1, "execute_steps", self.execute_steps, "None or >= 1")
        check(self.hidden >= 1 and self.layers >= 1, "hidden/layers", (self.hidden, self.layers), "positive integers")
        check(self.lr > 0, "lr", self.lr, "> 0")
        check(0 < self.gamma <= 1, "gamma", self.gamma, "in (0, 1]")
        check(0 < self.tau <= 1, "tau", self.tau, "in (0, 1]")
        check(self.alpha_init > 0, "alpha_init", self.alpha_init, "> 0")
        check(self.num_qvalue_nets >= 1, "num_qvalue_nets", self.num_qvalue_nets, ">= 1")
        check(self.batch_size >= 1, "batch_size", self.batch_size, ">= 1")
        check(self.buffer_size >= self.batch_size, "buffer_size", self.buffer_size, f">= batch_size ({self.batch_size})")
        check(self.utd_ratio > 0, "utd_ratio", self.utd_ratio, "> 0")
        check(self.warmup_transitions >= 0, "warmup_transitions", self.warmup_transitions, ">= 0")
        check(self.ppo_epochs >= 1 and self.ppo_minibatch >= 1, "ppo_epochs/ppo_minibatch",
              (self.ppo_epochs, self.ppo_minibatch), "positive integers")
        check(0 < self.clip_epsilon < 1, "clip_epsilon", self.clip_epsilon, "in (0, 1)")
        check(self.max_grad_norm > 0, "max_grad_norm", self.max_grad_norm, "> 0")
        check(0 <= self.gae_lambda <= 1, "gae_lambda", self.gae_lambda, "in [0, 1]")
        check(self.frames_per_batch >= 1, "frames_per_batch", self.frames_per_batch, ">= 1")
        check(self.total_transitions >= 1, "total_transitions", self.total_transitions, ">= 1")
        check(self.eval_every >= 0, "eval_every", self.eval_every, ">= 0 (0: no evaluation during training)")
        check(self.eval_episodes >= 1, "eval_episodes", self.eval_episodes, ">= 1")
        check(self.ckpt_every >= 1, "ckpt_every", self.ckpt_every, ">= 1")
