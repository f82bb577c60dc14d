"""DSRL: fine-tune a trained GeoAlign policy by learning its flow's initial noise, with TorchRL.

The flow head, the aligner and the encoders stay frozen (:class:`~geoalign_rl.finetune.latent_policy.FrozenBase`);
a small TanhNormal policy over the noise of the chunk is trained on the noise-space env
(:func:`~geoalign_rl.finetune.noise_env.make_noise_env`) with

* ``sac`` (default): TorchRL ``Collector`` -> ``ReplayBuffer(LazyTensorStorage)`` -> ``SACLoss``
  (twin critics, learned temperature) + ``SoftUpdate`` target networks, ``utd_ratio`` gradient steps
  per collected transition after ``warmup_transitions`` transitions of the base policy's own noise
  (``N(0, I)`` clipped to the box);
* ``ppo``: ``ClipPPOLoss`` + ``GAE`` on each collected batch (on-policy; no buffer).

A run lives in one directory::

    RUN/
      run.json                 task, base policy, FinetuneConfig (a rerun may change total_transitions,
                               ckpt_every and eval_every; other changed settings are refused)
      base_policy/             a copy of the frozen base checkpoint (the run is self-contained)
      checkpoints/last.pt      resumable state: noise policy, critics, targets, temperature, optimizer,
                               RNG, counters, scalars, and the replay buffer when save_buffer=True
      latent_policy/           the noise policy alone (safetensors + json), what `geoalign eval --finetuned` loads
      eval/episodes.base.jsonl         the base policy on the evaluation seeds (before fine-tuning)
      eval/episodes.t<N>.jsonl         the fine-tuned policy after N transitions, same seeds
      eval/results.md          success with Wilson 95% intervals, one row per evaluation
      scalars.csv              per collector batch: transitions, updates, losses, alpha, rewards

Checkpoints are atomic (temporary file + ``os.replace``), written every ``ckpt_every`` transitions,
at the end and on Ctrl-C or SIGTERM, and loaded with ``weights_only=True``. Rerunning resumes from
``last.pt``: the learner state is exact (with the buffer, when saved); the environment is not (the
episode in flight is abandoned and new episodes start with fresh seeds), and the buffer's write
position restarts after its restored contents. Evaluations use
:func:`~geoalign_rl.evaluation.evaluate_to_log` (deterministic: the noise policy's squashed mean),
so an interrupted evaluation resumes without counting an episode twice.

Example:
    >>> import tempfile
    >>> from geoalign_rl.finetune.config import FinetuneConfig
    >>> FinetuneConfig.from_preset("tiny").algorithm
    'sac'
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import ClipPPOLoss, SACLoss, SoftUpdate
from torchrl.objectives.value import GAE

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_dir, atomic_torch_save, atomic_write, atomic_write_text
from geoalign_rl.config import ConfigError
from geoalign_rl.finetune.config import FinetuneConfig
from geoalign_rl.finetune.latent_policy import FinetunedActor, FrozenBase, make_latent_actor, make_qvalue, make_value
from geoalign_rl.finetune.noise_env import make_noise_env
from geoalign_rl.progress import get_logger, progress
from geoalign_rl.run_dir import file_sha256
from geoalign_rl.run_lock import run_lock

__all__ = ["DSRLTrainer", "load_finetuned_policy", "read_training_seeds", "FORMAT"]

log = get_logger(__name__)

FORMAT = "geoalign_rl.finetune/1"
# Settings a resumed run may change (when it stops, how often it checkpoints and evaluates); the rest
# would change what is learned or measured.
_SCHEDULE_FIELDS = ("total_transitions", "ckpt_every", "eval_every")
_TRANSITION_KEYS = [
    keys.LATENT_OBSERVATION, keys.LATENT_ACTION,
    (keys.NEXT, keys.LATENT_OBSERVATION), (keys.NEXT, keys.REWARD), (keys.NEXT, keys.DONE), (keys.NEXT, keys.TERMINATED),
]


def _write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def _interrupt_on_sigterm():
    """Makes SIGTERM (``kill``, ``timeout``, a scheduler's preemption) raise ``KeyboardInterrupt`` like Ctrl-C,
    so the loop saves its checkpoint; returns the previous handler (``None`` off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    return signal.signal(signal.SIGTERM, interrupt)


class _BehaviorPolicy(TensorDictModuleBase):
    """What the collector runs: the base policy's own noise (``N(0, I)`` clipped) during warm-up, then the actor."""

    def __init__(self, actor, bound: float, latent_dim: int):
        super().__init__()
        self.actor, self.bound, self.latent_dim = actor, bound, latent_dim
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys
        self.warmup = False

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.warmup:
            noise = torch.randn(*tensordict.batch_size, self.latent_dim).clamp_(-self.bound, self.bound)
            tensordict.set(keys.LATENT_ACTION, noise)
            return tensordict
        return self.actor(tensordict)


class DSRLTrainer:
    """The resumable DSRL loop of one run directory.

    Args:
        policy_dir: the trained base policy (a ``save_policy`` directory); copied into the run.
        run_dir: the run directory (created; an existing run resumes).
        config: the run's :class:`FinetuneConfig` (default: ``cpu`` preset). A rerun must pass the
            same config as the run was started with.
        task: the task id to build envs with :func:`~geoalign_rl.tasks.make_env` (at the base policy's
            cameras and image size).
        env_factory: instead of ``task``: ``() -> EnvBase`` for the training and evaluation envs.
        env_overrides: extra ``make_env`` settings (e.g. ``max_episode_steps``).
        show_progress: draw a progress bar over the transitions.
    """

    def __init__(self, policy_dir: str | os.PathLike, run_dir: str | os.PathLike, config: FinetuneConfig | None = None,
                 *, task: str | None = None, env_factory: Callable[[], EnvBase] | None = None,
                 env_overrides: dict[str, Any] | None = None, show_progress: bool = True):
        from geoalign_rl.policy.checkpoint import is_composed, load_policy, read_config

        if (task is None) == (env_factory is None):
            raise ValueError("give exactly one of task= (a registered task id) or env_factory= (() -> env)")
        if (Path(policy_dir) / "config.json").is_file() and is_composed(policy_dir):  # DSRL steers one flow head's noise: the controller's, not a composition
            raise ConfigError(f"{policy_dir} is a composed policy (a reader and a controller): fine-tuning needs one "
                              "policy's checkpoint; give its reader/ or controller/")
        self.config = config or FinetuneConfig.from_preset("cpu")
        if task is not None:  # its evaluations must be held out from the base policy's demonstrations
            from geoalign_rl.policy.checkpoint import demo_seed_overlap, read_demo_seeds

            seen = (read_demo_seeds(policy_dir) or {}).get(task, set())
            overlap = demo_seed_overlap(seen, self.config.eval_seed, self.config.eval_episodes, task)
            if overlap:
                raise ConfigError(f"eval_seed={self.config.eval_seed} is invalid: its {overlap}, so the fine-tuning "
                                  f"scores would not be held out: expected seeds they never used (e.g. eval_seed="
                                  f"{max(seen) + 1}, geoalign finetune --eval-seed {max(seen) + 1})")
        self.run_dir = Path(run_dir)
        self.show_progress = show_progress
        base_copy = self.run_dir / "base_policy"
        meta = {"format": FORMAT, "task": task, "base_policy": str(Path(policy_dir).resolve()),
                "config": self.config.to_dict()}
        run_json = self.run_dir / "run.json"
        if run_json.is_file():
            saved = json.loads(run_json.read_text())
            if saved.get("format") != FORMAT:
                raise ConfigError(f"{run_json} has format {saved.get('format')!r}: expected {FORMAT!r}")
            # A setting added after the run started was, for that run, its default.
            defaults = FinetuneConfig().to_dict()
            saved["config"] = {**{k: defaults[k] for k in meta["config"] if k not in saved["config"]}, **saved["config"]}
            diff = {k: (saved["config"].get(k), v) for k, v in meta["config"].items()
                    if saved["config"].get(k) != v and k not in _SCHEDULE_FIELDS}
            if diff or saved["task"] != task:
                raise ConfigError(f"{self.run_dir} was started with other settings (run vs now: {diff}, task "
                                  f"{saved['task']!r} vs {task!r}): rerun with the same ones to resume, or use a new --out")
            same = read_config(policy_dir).to_dict() == read_config(base_copy).to_dict() and file_sha256(
                Path(policy_dir) / "model.safetensors") == file_sha256(base_copy / "model.safetensors")
            if not same:
                raise ConfigError(f"{policy_dir} is not the base policy of {self.run_dir} (its copy is {base_copy})")
            if saved["config"] != meta["config"]:
                _write_json(run_json, {**saved, "config": meta["config"]})  # the new schedule
        else:
            with atomic_dir(base_copy) as tmp:
                for name in ("model.safetensors", "config.json"):
                    shutil.copy2(Path(policy_dir) / name, tmp / name)
            _write_json(run_json, meta)
        self.task = task
        self.base = FrozenBase(load_policy(base_copy))
        cfg = self.base.config
        overrides = {**cfg.env_options(), **(env_overrides or {})}  # its cameras, zoom, oracle state
        if env_factory is None:
            from functools import partial

            from geoalign_rl.tasks import make_env

            env_factory = partial(make_env, task, **overrides)
        self.env_factory = env_factory
        self.execute_steps = cfg.replan_every if self.config.execute_steps is None else self.config.execute_steps
        c = self.config
        nets = dict(hidden=c.hidden, layers=c.layers, layer_norm=c.layer_norm)
        self.actor = make_latent_actor(self.base.obs_dim, self.base.latent_dim, bound=c.noise_bound,
                                       return_log_prob=c.algorithm == "ppo", **nets)
        if c.algorithm == "sac":
            self.loss = SACLoss(self.actor, make_qvalue(self.base.obs_dim, self.base.latent_dim, **nets),
                                num_qvalue_nets=c.num_qvalue_nets, loss_function="l2", alpha_init=c.alpha_init,
                                target_entropy="auto" if c.target_entropy is None else c.target_entropy)
            self.loss.make_value_estimator(gamma=c.gamma)
            self.target_updater = SoftUpdate(self.loss, tau=c.tau)
            self.buffer = ReplayBuffer(storage=LazyTensorStorage(c.buffer_size), batch_size=c.batch_size)
        else:
            value = make_value(self.base.obs_dim, **nets)
            self.loss = ClipPPOLoss(self.actor, value, clip_epsilon=c.clip_epsilon, entropy_coeff=c.entropy_coef,
                                    loss_critic_type="l2", normalize_advantage=True)
            self.gae = GAE(gamma=c.gamma, lmbda=c.gae_lambda, value_network=value, average_gae=False)
            self.target_updater = self.buffer = None
        self.optimizer = torch.optim.Adam([p for p in self.loss.parameters() if p.requires_grad], lr=c.lr)
        self.transitions = self.updates = 0
        self.next_eval = 0
        self.scalars: list[dict[str, float]] = []
        self.training_seeds: set[int] = set()  # reset seeds of the RL episodes so far (never evaluation seeds)

    # -- paths --------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoints" / "last.pt"

    # -- checkpoints --------------------------------------------------------------------------
    def save(self) -> Path:
        """Writes ``checkpoints/last.pt``, ``latent_policy/`` and ``scalars.csv`` (atomically)."""
        from geoalign_rl.policy.checkpoint import seed_ranges

        buffer = None
        if self.buffer is not None and self.config.save_buffer and len(self.buffer):
            buffer = self.buffer[:].to_dict()
        state = {"format": FORMAT, "transitions": self.transitions, "updates": self.updates, "next_eval": self.next_eval,
                 "loss": self.loss.state_dict(), "optimizer": self.optimizer.state_dict(), "rng": torch.get_rng_state(),
                 "buffer": buffer, "scalars": self.scalars, "config": self.config.to_dict(),
                 "training_seeds": sorted(self.training_seeds)}
        atomic_torch_save(self.checkpoint_path, state)
        weights = {k: v.detach().cpu().contiguous() for k, v in self.actor.state_dict().items()}
        folder = self.run_dir / "latent_policy"
        atomic_write(folder / "model.safetensors", lambda p: save_file(weights, p, metadata={"format": FORMAT}))
        _write_json(folder / "config.json", {"format": FORMAT, "config": self.config.to_dict(), "obs_dim": self.base.obs_dim,
                                             "latent_dim": self.base.latent_dim, "execute_steps": self.execute_steps,
                                             "transitions": self.transitions,
                                             # what a held-out evaluation of the run must miss, with the base's demo seeds
                                             "training_seeds": {self.task or "unknown": seed_ranges(self.training_seeds)}})
        if self.scalars:
            def write_csv(p: str) -> None:
                with open(p, "w", newline="") as f:
                    writer = csv.DictWriter(f, fieldnames=list(self.scalars[-1]))
                    writer.writeheader()
                    writer.writerows(self.scalars)
            atomic_write(self.run_dir / "scalars.csv", write_csv)
        return self.checkpoint_path

    def load(self) -> bool:
        """Restores ``checkpoints/last.pt`` if there is one; returns whether it did."""
        if not self.checkpoint_path.is_file():
            return False
        state = torch.load(self.checkpoint_path, weights_only=True)
        if state.get("format") != FORMAT:
            raise ConfigError(f"{self.checkpoint_path} has format {state.get('format')!r}: expected {FORMAT!r}")
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng"])
        self.transitions, self.updates, self.next_eval = state["transitions"], state["updates"], state["next_eval"]
        self.scalars = list(state["scalars"])
        self.training_seeds = {int(x) for x in state.get("training_seeds", [])}  # a run from before: none recorded
        if self.buffer is not None and state["buffer"] is not None:
            data = TensorDict.from_dict(state["buffer"], auto_batch_size=True, batch_dims=1)
            self.buffer.extend(data)
        log.info("resumed %s at %d transitions (%d updates, buffer %s)", self.run_dir, self.transitions, self.updates,
                 "restored" if state["buffer"] is not None else "empty")
        return True

    # -- evaluation ---------------------------------------------------------------------------
    def evaluate(self, label: str, actor) -> dict[str, float]:
        """Evaluates ``actor`` (chunks executed ``execute_steps`` at a time) on the run's seeds; logs to ``eval/``."""
        from geoalign_rl.evaluation import evaluate_to_log
        from geoalign_rl.policy.replanning import ReplanningPolicy

        c = self.config
        env = self.env_factory()
        task = self.task or str(env.__dict__.get("task_id", "task"))
        path = self.run_dir / "eval" / f"episodes.{label}.jsonl"
        try:
            with torch.no_grad():
                records = evaluate_to_log(env, ReplanningPolicy(actor, self.execute_steps), path, task=task,
                                          num_episodes=c.eval_episodes, seed=c.eval_seed,
                                          extra={"variant": label, "transitions": self.transitions},
                                          demo_seeds=self.training_seeds)  # a long run's RL episodes may reach them
        finally:
            env.close()
        self._write_results()
        rate = sum(bool(r["success"]) for r in records) / max(len(records), 1)
        log.info("evaluation %s: success %.1f%% over %d episodes", label, 100 * rate, len(records))
        return {"success_rate": rate, "episodes": len(records)}

    def _write_results(self) -> None:
        from geoalign_rl.reporting.episode_log import EpisodeLog
        from geoalign_rl.reporting.success_table import markdown_table, summarize

        logs = sorted((self.run_dir / "eval").glob("episodes.*.jsonl"))
        records = [r for p in logs for r in EpisodeLog(p).records()]
        if not records:
            return
        order = [p.name[len("episodes."):-len(".jsonl")] for p in logs]
        order = (["base"] if "base" in order else []) + sorted(o for o in order if o != "base")
        table = markdown_table(summarize(records), row_order=order)
        text = (f"# Fine-tuning evaluations of {self.run_dir}\n\nSeeds {self.config.eval_seed} .. "
                f"{self.config.eval_seed + self.config.eval_episodes - 1}; success % [Wilson 95% interval]. "
                "`base`: the frozen policy before fine-tuning; `tN`: after N transitions.\n\n" + table + "\n")
        atomic_write_text(self.run_dir / "eval" / "results.md", text)

    # -- updates ------------------------------------------------------------------------------
    def _sac_updates(self, batch: TensorDictBase) -> dict[str, float]:
        c = self.config
        self.buffer.extend(batch.select(*_TRANSITION_KEYS).reshape(-1))
        if self.transitions < c.warmup_transitions or len(self.buffer) < c.batch_size:
            return {}
        n = max(1, round(c.utd_ratio * batch.numel()))
        totals: dict[str, float] = {}
        for _ in range(n):
            out = self.loss(self.buffer.sample())
            total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            self.optimizer.step()
            self.target_updater.step()
            self.updates += 1
            for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
                totals[k] = totals.get(k, 0.0) + float(out[k].detach()) / n
        return totals

    def _ppo_updates(self, batch: TensorDictBase) -> dict[str, float]:
        c = self.config
        data = batch.reshape(-1) if batch.batch_dims > 1 else batch
        with torch.no_grad():
            self.gae(data)
        flat = data.reshape(-1)
        totals: dict[str, float] = {}
        steps = 0
        for _ in range(c.ppo_epochs):
            for idx in torch.randperm(flat.numel()).split(c.ppo_minibatch):
                out = self.loss(flat[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                torch.nn.utils.clip_grad_norm_(self.loss.parameters(), c.max_grad_norm)
                self.optimizer.step()
                self.updates += 1
                steps += 1
                for k in ("loss_objective", "loss_critic", "loss_entropy"):
                    totals[k] = totals.get(k, 0.0) + float(out[k].detach())
        return {k: v / steps for k, v in totals.items()}

    # -- the loop -----------------------------------------------------------------------------
    def finetuned_actor(self) -> FinetunedActor:
        """The base policy driven by the current noise policy (what the evaluations run)."""
        return FinetunedActor(self.base, self.actor)

    def train(self) -> dict[str, Any]:
        """Runs (or resumes) the run to ``total_transitions``; returns the final counters and evaluation.

        A second process on the same run directory is refused while this one runs (:func:`run_lock`).
        """
        with run_lock(self.run_dir):
            return self._train()

    def _train(self) -> dict[str, Any]:
        from torchrl.collectors import Collector

        c = self.config
        resumed = self.load()
        if not resumed:
            torch.manual_seed(c.seed)
        result: dict[str, Any] = {"resumed": resumed, "interrupted": False}
        if c.eval_every and not (self.run_dir / "eval" / "results.md").is_file():
            result["base"] = self.evaluate("base", self.base.actor)
        self._maybe_evaluate(result)  # an evaluation that an interruption cut short resumes first
        remaining = c.total_transitions - self.transitions
        if remaining <= 0:
            result.update(transitions=self.transitions, updates=self.updates)
            return result
        env = make_noise_env(self.env_factory(), self.base, reward=c.reward, success_bonus=c.success_bonus,
                             step_penalty=c.step_penalty,
                             noise_bound=c.noise_bound, execute_steps=self.execute_steps)
        env.set_seed(c.seed + 100_003 * self.transitions)  # fresh training episodes after a resume
        behavior = _BehaviorPolicy(self.actor, c.noise_bound, self.base.latent_dim)
        frames = math.ceil(remaining / c.frames_per_batch) * c.frames_per_batch
        collector = Collector(env, behavior, frames_per_batch=c.frames_per_batch, total_frames=frames,
                              exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False)
        since_ckpt = 0
        previous = _interrupt_on_sigterm()
        try:
            behavior.warmup = c.algorithm == "sac" and self.transitions < c.warmup_transitions
            bar = progress(collector, desc="dsrl", total=frames // c.frames_per_batch) if self.show_progress else collector
            for batch in bar:
                n = batch.numel()
                self.transitions += n
                since_ckpt += n
                stats = self._sac_updates(batch) if c.algorithm == "sac" else self._ppo_updates(batch)
                self._record(batch, stats)
                behavior.warmup = c.algorithm == "sac" and self.transitions < c.warmup_transitions
                if since_ckpt >= c.ckpt_every:
                    self.save()
                    since_ckpt = 0
                self._maybe_evaluate(result)
                if self.transitions >= c.total_transitions:
                    break
        except KeyboardInterrupt:
            log.warning("interrupted at %d transitions: saving %s", self.transitions, self.checkpoint_path)
            result["interrupted"] = True
        finally:
            collector.shutdown()
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        self.save()  # at the end and on Ctrl-C (after another error, the last periodic checkpoint stands)
        result.update(transitions=self.transitions, updates=self.updates)
        return result

    def _maybe_evaluate(self, result: dict[str, Any]) -> None:
        """Evaluates the current noise policy once ``eval_every`` transitions have passed since the last one.

        The checkpoint is written first and the counter advanced only after the evaluation, so an
        evaluation interrupted midway is finished (its episode log resumed) when the run resumes.
        """
        every = self.config.eval_every
        if every and self.transitions >= self.next_eval + every:
            self.save()
            result["last_eval"] = self.evaluate(f"t{self.transitions:07d}", self.finetuned_actor())
            self.next_eval = self.transitions - self.transitions % every

    def _record(self, batch: TensorDictBase, stats: dict[str, float]) -> None:
        if keys.SEED in batch.keys():  # the episodes' reset seeds (-1: an unseeded reset)
            self.training_seeds.update(s for s in batch.get(keys.SEED).reshape(-1).tolist() if s >= 0)
        done = batch.get((keys.NEXT, keys.DONE)).reshape(-1)
        returns = batch.get((keys.NEXT, keys.EPISODE_RETURN)).reshape(-1)[done]
        success = batch.get((keys.NEXT, keys.SUCCESS)).reshape(-1)[done]
        row = {"transitions": self.transitions, "updates": self.updates,
               "chunk_reward": float(batch.get((keys.NEXT, keys.REWARD)).mean()),
               "episodes": int(done.sum()),
               "episode_return": float(returns.mean()) if done.any() else float("nan"),
               "episode_success": float(success.float().mean()) if done.any() else float("nan")}
        for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "loss_objective", "loss_critic", "loss_entropy"):
            row[k] = stats.get(k, float("nan"))
        self.scalars.append(row)


def read_training_seeds(run_dir: str | os.PathLike) -> dict[str, set[int]] | None:
    """The reset seeds of a fine-tuning run's RL episodes per task (its ``latent_policy/config.json``);
    ``None`` for a run saved before they were recorded."""
    meta_path = Path(run_dir) / "latent_policy" / "config.json"
    if not meta_path.is_file():
        return None
    recorded = json.loads(meta_path.read_text()).get("training_seeds")
    if recorded is None:
        return None
    return {task: {s for a, b in runs for s in range(int(a), int(b) + 1)} for task, runs in recorded.items()}


def load_finetuned_policy(run_dir: str | os.PathLike) -> FinetunedActor:
    """The fine-tuned policy of a run: its base policy copy driven by ``latent_policy/``.

    Its ``execute_steps`` attribute is the number of actions per chunk it was trained with (pass it as
    ``ReplanningPolicy(actor, actor.execute_steps)`` to evaluate it as trained).
    """
    from geoalign_rl.policy.checkpoint import load_policy

    run_dir = Path(run_dir)
    folder = run_dir / "latent_policy"
    meta_path = folder / "config.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} does not exist: expected a run directory written by `geoalign finetune`")
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != FORMAT:
        raise ConfigError(f"{meta_path} has format {meta.get('format')!r}: expected {FORMAT!r}")
    cfg = FinetuneConfig.from_dict(meta["config"])
    base = FrozenBase(load_policy(run_dir / "base_policy"))
    if (base.obs_dim, base.latent_dim) != (meta["obs_dim"], meta["latent_dim"]):
        raise ConfigError(f"{folder} was trained for obs/latent dims {(meta['obs_dim'], meta['latent_dim'])}, "
                          f"the base policy in {run_dir / 'base_policy'} has {(base.obs_dim, base.latent_dim)}")
    actor = make_latent_actor(base.obs_dim, base.latent_dim, bound=cfg.noise_bound, hidden=cfg.hidden,
                              layers=cfg.layers, layer_norm=cfg.layer_norm, return_log_prob=cfg.algorithm == "ppo")
    actor.load_state_dict(load_file(str(folder / "model.safetensors")), strict=True)
    policy = FinetunedActor(base, actor.eval())
    policy.execute_steps = int(meta["execute_steps"])
    return policy
