"""A learned policy's own rollouts, recorded into a demonstration store: DAgger's states for a readout.

A policy with an object-pose readout (``geoalign train --object-pose-readout``) is trained on the
expert's frames, but in closed loop it visits other states: the arms elsewhere, the cube nudged or
half-hidden, and there its readout errs (3 to 4 cm on ALOHA transfer_cube against 0.7 cm on held-out
demonstrations, ``benchmarks/readout_closed_loop.py``). DAgger (Ross et al. 2011) answers covariate
shift by labelling the states the learner itself visits. For the readout the label is free: an env
built with ``oracle=True`` serves the true object poses beside the images.

:func:`record_rollouts` runs the policy as deployed (its joint state only, through
:class:`~geoalign_rl.diagnostics.readout_closed_loop.OracleFedPolicy`; replanning or ACT ensembling as
evaluated) on the oracle env, one seed per episode, and commits each whole episode to a
:class:`~geoalign_rl.demos.DemoStore`, failures included (they hold the states that matter most).
A frame keeps the images, the full oracle state (joint state, then the true poses) and the action the
policy executed; that action is no expert label, so these stores train only the readout:
``geoalign train --pose-demos STORE --pose-share F`` mixes them into each batch with every action
step masked out of the flow loss (:func:`geoalign_rl.training.behavior_cloning.train_policy`).

Rerunning with the same ``out`` skips the seeds the store already holds (episodes are committed one
by one); another policy or setting is refused, so one store holds the visits of one policy.

Pick rollout seeds apart from the demonstrations', the validation seeds and the test seeds (the
ladder uses 3000+).

Usage (the teacher-forced policy of the learning ladder, 40 seeds)::

    actor = load_policy("runs/ladder/rung2p/train_teach_12k/policy").eval()
    actor.set_inference(initial_noise="zeros")
    record_rollouts(actor, "aloha/transfer_cube", "runs/demos/tc_rollouts", seeds=range(3000, 3040),
                    ensemble_decay=0.01)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.progress import get_logger

__all__ = ["record_rollouts", "RolloutReport"]

log = get_logger(__name__)


@dataclasses.dataclass
class RolloutReport:
    """What :func:`record_rollouts` left in the store."""

    root: Path
    episodes: int  # rollouts in the store
    successes: int  # of them, solved
    added: int  # committed by this call


class _StepPolicy:
    """``td -> action`` for :func:`~geoalign_rl.demos.recording.record_episode`: marks the first call of
    each episode as a reset (``is_init``) for the replanning wrapper's cache or ensemble."""

    def __init__(self, fed: Any):
        self.fed, self.first = fed, True
        self.carry: TensorDictBase | None = None  # the replanning wrapper's cached chunk and step count

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        td = td.copy()  # the recorded frame keeps the env's observation only
        if self.carry is not None:  # a TorchRL collector carries these from step to step; so do we
            td.update(self.carry)
        td.set("is_init", torch.tensor([self.first]))
        self.first = False
        out = self.fed(td)
        self.carry = out.select(*[k for k in self.fed.out_keys if k != keys.ACTION], strict=False).copy()
        return out.get(keys.ACTION)


def _identity(settings: dict | None) -> dict | None:
    """What a rollout store pins: its settings, with the policy's name left out where its weights are pinned
    (the digest names the policy; a run directory copied or moved keeps its stores)."""
    if settings is None or "weights" not in settings:
        return settings
    return {k: v for k, v in settings.items() if k != "policy"}


def record_rollouts(actor: Any, task: str, out: str | os.PathLike, *, seeds: Iterable[int],
                    pose_source: str = "predicted", ensemble_decay: float | None = None,
                    replan_every: int | None = None, policy_name: str = "", policy_digest: str = "",
                    **env_options: Any) -> RolloutReport:
    """Records ``actor``'s rollouts on ``task``, one per seed, into the store at ``out``.

    Args:
        actor: a :class:`~geoalign_rl.policy.actor.GeoAlignActor` with an object-pose readout, with its
            inference settings (e.g. ``set_inference(initial_noise="zeros")``); it is put in eval mode.
        seeds: the reset seeds; those already in the store are skipped.
        pose_source: what the head reads (``"predicted"``: the policy as deployed; ``"privileged"``:
            the true pose, for states nearer the expert's).
        ensemble_decay, replan_every: chunk execution (default: the actor's config).
        policy_name: provenance written to the store (e.g. the policy directory).
        policy_digest: the policy's ``weights_digest``, pinned with the settings (a store refuses rollouts of
            other weights under the same name).
        env_options: more ``make_env`` options (e.g. ``max_episode_steps``).
    """
    from geoalign_rl.demos import DemoWriter
    from geoalign_rl.demos.recording import record_episode
    from geoalign_rl.diagnostics.readout_closed_loop import OracleFedPolicy
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.tasks import make_env

    if keys.POSE_STAGE not in actor.module:
        raise ConfigError("record_rollouts needs a policy with an object-pose readout (trained with "
                          "--object-pose-readout): the rollouts' labels are the true poses it reads")
    seeds = [int(s) for s in seeds]
    if not seeds or min(seeds) < 0:
        raise ConfigError(f"seeds={seeds[:5]}... is invalid: expected at least one non-negative seed")
    actor.eval()
    chunks = ReplanningPolicy(actor, replan_every, ensemble_decay=ensemble_decay)
    fed = OracleFedPolicy(chunks, actor, pose_source)
    # what the store pins: the settings in effect (the policy's defaults resolved)
    settings = _jsonable({"policy": str(policy_name), **({"weights": policy_digest} if policy_digest else {}),
                          "pose_source": pose_source,
                          "ensemble_decay": None if chunks.ensemble is None else chunks.ensemble.decay,
                          "replan_every": chunks.replan_every, "initial_noise": actor.config.initial_noise,
                          # the frames' zoom (the policy's), which training checks: only when there is one, so
                          # unzoomed stores recorded before it was pinned resume
                          **({"camera_zoom": dict(actor.config.camera_zoom)} if actor.config.camera_zoom else {}),
                          "env_options": {k: v for k, v in sorted(env_options.items())}})
    out = Path(out)
    env = None
    try:
        with DemoWriter(out, metadata=None) as writer:
            recorded = writer.manifest.get("collection", {}).get("rollouts")
            if writer.num_episodes and recorded is None:
                raise ConfigError(f"{out} is not a rollout store (its {writer.num_episodes} episodes were collected "
                                  "otherwise): use another --out")
            if writer.num_episodes and _identity(recorded) != _identity(settings):
                raise ConfigError(f"{out} holds rollouts recorded with {recorded}: expected {settings} "
                                  "(one store per policy and setting; use another --out)")
            done, kept = writer.attempted_seeds(task), writer.num_episodes > 0
        todo = [s for s in seeds if s not in done]
        env = make_env(task, **{**actor.config.env_options(), "depth": False, **env_options, "oracle": True})
        actor.config.check_env(_JointStateView(env, actor.config.state_dim))
        added = 0
        # the first recorder's settings are kept (each episode names its own policy); a store left without
        # episodes (a first run that stopped in its first episode) takes this run's
        with DemoWriter(out, metadata={"rollouts": recorded if kept else settings}) as writer:
            for seed in todo:
                with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
                    frames, success = record_episode(env, seed, policy=_StepPolicy(fed))
                writer.add_episode(frames, task=task, seed=seed, success=success, instruction=env.instruction,
                                   extra={"source": "policy", "policy": str(policy_name)})
                added += 1
                solved = sum(e.success for e in writer.episodes)
                log.info("%s seed %d: %s in %d steps (%d/%d rollouts solved)", task, seed,
                         "solved" if success else "failed", frames.batch_size[0], solved, writer.num_episodes)
        with DemoWriter(out) as writer:
            return RolloutReport(root=out, episodes=writer.num_episodes,
                                 successes=sum(e.success for e in writer.episodes), added=added)
    finally:
        fed.close()
        if env is not None:
            env.close()


class _JointStateView:
    """The env as the policy sees it behind :class:`OracleFedPolicy`: its first ``state_dim`` entries."""

    def __init__(self, env: Any, state_dim: int):
        self.camera_names, self.image_size, self.action_dim = env.camera_names, env.image_size, env.action_dim
        self.camera_zoom = dict(getattr(env, "camera_zoom", {}))
        self.state_layout = list(env.state_layout)[:state_dim]


def _jsonable(value: Any) -> Any:
    """``value`` as the manifest's JSON gives it back (tuples as lists)."""
    import json

    return json.loads(json.dumps(value))
