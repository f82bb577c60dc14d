"""How good is an object-pose readout in closed loop, and what would a perfect one buy?

A policy with an :class:`~geoalign_rl.models.object_pose_readout.ObjectPoseReadout` reads the task
objects' poses off its images and hands the prediction to its action head. On held-out
*demonstrations* the readout's error is small (``val_object_position_error_cm``), but in closed loop
the arm visits states no demonstration shows, and the readout may drift with it. This diagnostic
runs the policy on an env built with ``oracle=True``, which serves the true poses after the joint
state, and gives the policy only what it is deployed with (the first ``config.state_dim`` entries):

- ``pose_source="predicted"``: the policy as deployed; each time the readout runs, its position error
  (cm, ``x, y, z``) against the env's true pose is recorded for every task object (``bodies``: on an
  ALOHA plate task the plate and the block, read off the env's ``state_layout``);
- ``pose_source="privileged"``: the head reads the env's **true** pose instead of the prediction
  (normalized by the readout's own statistics), the readout still runs and is still measured. Its
  success rate is what a perfect readout would give this head; the gap to ``predicted`` is what the
  readout's closed-loop error costs;
- with a ``controller`` (:class:`~geoalign_rl.policy.composed_policy.ComposedPolicy`): the readout's
  predictions are fed to a state-only oracle policy instead of the readout policy's own head
  (perception, then control).

The policy's weights and its stages are not changed: a forward hook on the pose stage records the
prediction and, with ``privileged``, replaces the head's state input.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> actor = make_policy(tiny_config(object_pose_dim=3), variant="rgb_only")
    >>> fed = OracleFedPolicy(actor, actor, pose_source="privileged")
    >>> td = TensorDict({keys.image_key(c): torch.zeros(3, 28, 28, dtype=torch.uint8) for c in actor.config.camera_names}, [])
    >>> td[keys.STATE] = torch.zeros(actor.config.state_dim + 3)   # joint state, then the true pose
    >>> td[keys.INSTRUCTION] = "pick"
    >>> fed(td)[keys.ACTION_CHUNK].shape, td[keys.STATE].shape     # the env's full state is given back
    (torch.Size([4, 3]), torch.Size([8]))
    >>> len(fed.rows)                                              # one readout error recorded
    1
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from geoalign_rl import keys
from geoalign_rl.policy.composed_policy import ComposedPolicy
from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

__all__ = ["POSE_SOURCES", "OracleFedPolicy", "ReadoutStep", "closed_loop_readout",
           "format_closed_loop"]

POSE_SOURCES = ("predicted", "privileged")


@dataclass(frozen=True)
class ReadoutStep:
    """One run of the readout in closed loop: episode ``seed``, env step ``t``, position error (cm) of
    the first object, and of each object by name (``by_body``; empty when the layout was not given)."""

    seed: int
    t: int
    error_cm: float
    by_body: dict[str, float] = field(default_factory=dict, hash=False)


class OracleFedPolicy(TensorDictModuleBase):
    """Runs ``policy`` (built on ``actor``, which has an object-pose readout) on an oracle env.

    Args:
        policy: what executes the actor (the actor itself or a
            :class:`~geoalign_rl.policy.replanning.ReplanningPolicy` around it).
        actor: the :class:`~geoalign_rl.policy.actor.GeoAlignActor` with a pose stage.
        pose_source: ``"predicted"`` (the head reads the readout, as deployed) or ``"privileged"``
            (the head reads the env's true pose).
        bodies: ``{name: offset of its x in the pose}`` of the objects whose error is recorded
            (:func:`geoalign_rl.envs.aloha.pose_bodies`); ``None``: the first three entries only, as ``error_cm``.

    The input's :data:`~geoalign_rl.keys.STATE` is ``[state_dim + object_pose_dim]`` (the oracle env's);
    the policy sees ``[state_dim]``, and the full state is put back afterwards. :attr:`rows` collects a
    :class:`ReadoutStep` per readout call and env (``t`` counts from each ``is_init``). The actor must
    run on every env at each call: one env, or a batch that replans every step (ensembling).
    """

    def __init__(self, policy: Any, actor: Any, pose_source: str = "predicted", init_key: str = "is_init",
                 bodies: dict[str, int] | None = None):
        super().__init__()
        if keys.POSE_STAGE not in actor.module:
            raise ValueError("OracleFedPolicy needs a policy with an object-pose readout (trained with "
                             "--object-pose-readout): this one has no pose stage")
        if pose_source not in POSE_SOURCES:
            raise ValueError(f"pose_source={pose_source!r} is invalid: expected one of {POSE_SOURCES}")
        self.policy, self.actor, self.pose_source, self.init_key = policy, actor, pose_source, init_key
        P = actor.config.object_pose_dim
        bad = {b: i for b, i in (bodies or {}).items() if not 0 <= i <= P - 3}
        if bad:
            raise ValueError(f"bodies={bad} is invalid: expected offsets of x, y, z inside the {P}-entry pose")
        self.bodies = dict(bodies or {})
        self.in_keys = list(getattr(policy, "in_keys", actor.in_keys))
        self.out_keys = list(getattr(policy, "out_keys", actor.out_keys))
        self.rows: list[ReadoutStep] = []
        self._true: torch.Tensor | None = None  # [B, P] the env's poses of the current call
        self._seeds: list[int] = []
        self._t: list[int] = []
        self._hook = actor.stage(keys.POSE_STAGE).register_forward_hook(self._on_pose)

    def close(self) -> None:
        """Removes the hook from the actor's pose stage."""
        self._hook.remove()

    def _on_pose(self, module, inputs, output):
        if self._true is None:  # the actor ran outside this wrapper's forward: leave it alone
            return output
        pose_n, head_state, *rest = output  # [*lead, P], [*lead, S + P] (and a keypoint readout's keypoints)
        readout, P = module.readout, pose_n.shape[-1]
        flat = pose_n.reshape(-1, P).float()  # [N, P]
        if flat.shape[0] != self._true.shape[0]:
            raise ValueError(f"the actor ran on {flat.shape[0]} of {self._true.shape[0]} envs (a partial replan): "
                             "OracleFedPolicy cannot tell which; run one env, or replan every step (ensembling)")
        true = self._true.float()  # [N, P]
        pred = readout.denormalize(flat)  # [N, P]
        error = 100 * (pred[..., :3] - true[..., :3]).norm(dim=-1)  # [N] cm
        by_body = {b: (100 * (pred[..., i:i + 3] - true[..., i:i + 3]).norm(dim=-1)).tolist()  # {body: [N] cm}
                   for b, i in self.bodies.items()}
        self.rows += [ReadoutStep(s, t, float(e), {b: float(v[n]) for b, v in by_body.items()})
                      for n, (s, t, e) in enumerate(zip(self._seeds, self._t, error.tolist()))]
        if self.pose_source == "privileged":  # the stage's outputs become the true pose (a composed policy reads pose_n)
            state = head_state.reshape(flat.shape[0], -1)[:, :-P]  # [N, S]
            taught = readout.normalize(true).to(state.dtype)  # [N, P]
            head_state = torch.cat([state, taught], dim=-1).reshape(head_state.shape)  # [*lead, S + P]
            pose_n = taught.to(pose_n.dtype).reshape(pose_n.shape)  # [*lead, P]
        return pose_n, head_state, *rest

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        S, P = self.actor.config.state_dim, self.actor.config.object_pose_dim
        full = tensordict.get(keys.STATE)  # [*B, S + P]
        if full.shape[-1] != S + P:
            raise ValueError(f"the env's state has {full.shape[-1]} entries: expected state_dim + object_pose_dim "
                             f"= {S + P} (build the env with oracle=True)")
        B = full.reshape(-1, S + P).shape[0]
        self._true = full.reshape(B, S + P)[:, S:]
        seeds = tensordict.get(keys.SEED, None)
        self._seeds = [-1] * B if seeds is None else [int(s) for s in seeds.reshape(B).tolist()]
        init = tensordict.get(self.init_key, None)
        init = [True] * B if init is None else init.reshape(B).tolist()
        if len(self._t) != B:
            self._t = [0] * B
        self._t = [0 if i else t + 1 for i, t in zip(init, self._t)]
        tensordict.set(keys.STATE, full[..., :S])
        try:
            out = self.policy(tensordict)
        finally:
            tensordict.set(keys.STATE, full)
            self._true = None
        out.set(keys.STATE, full)
        return out


def closed_loop_readout(actor: Any, task: str, *, episodes: int, seed: int, pose_source: str = "predicted",
                        ensemble_decay: float | None = None, replan_every: int | None = None,
                        controller: Any | None = None, **env_options: Any):
    """Evaluates ``actor`` on ``task`` (seeds ``seed ..``) with the env's true poses beside it.

    With ``controller`` (a state-only oracle policy) the chunks come from it, fed the actor's predicted
    poses (:class:`~geoalign_rl.policy.composed_policy.ComposedPolicy`, with the env's symmetric yaws made
    consistent as ``geoalign policy compose`` does); ``pose_source`` must then be ``"predicted"``. A composed
    ``actor`` (a checkpoint of ``geoalign policy compose``) runs as it is, with either source.

    ``env_options`` go to ``make_env`` beside the policy's own (e.g. ``max_episode_steps``). Returns
    ``(records, rows)``: the :class:`~geoalign_rl.evaluation.EpisodeRecord` of each episode and the
    :class:`ReadoutStep` of each readout call (one per env step and episode with ensembling), with the
    error of every object of the env's layout in ``by_body``."""
    from geoalign_rl.envs.aloha import pose_bodies
    from geoalign_rl.evaluation import evaluate
    from geoalign_rl.policy.replanning import ReplanningPolicy
    from geoalign_rl.tasks import make_env

    if controller is not None and pose_source != "predicted":
        raise ValueError(f"pose_source={pose_source!r} is invalid with a controller: expected 'predicted' (the "
                         "controller fed the true poses: a composed checkpoint with pose_source='privileged', or "
                         "benchmarks/symmetric_yaw_ceiling.py)")
    env = make_env(task, **{**actor.config.env_options(), **env_options, "oracle": True})
    try:
        S, P = actor.config.state_dim, actor.config.object_pose_dim
        layout = tuple(getattr(env, "state_layout", ()))[S:S + P]
        bodies = pose_bodies(layout)
        chunks = actor
        if controller is not None:  # as `geoalign policy compose` builds it: the env's symmetric yaws
            orders = dict(getattr(env, "oracle_yaw_symmetry", {}) or {})
            chunks = ComposedPolicy(actor, controller, SymmetricYaw(layout, orders) if orders else None)
        fed = OracleFedPolicy(ReplanningPolicy(chunks, replan_every, ensemble_decay=ensemble_decay), actor,
                              pose_source, bodies=bodies)
        try:
            with torch.inference_mode():
                records = evaluate(env, fed, num_episodes=episodes, seed=seed, task=task)
        finally:
            fed.close()
    finally:
        env.close()
    ran = {r.seed for r in records}  # the collector may start an episode past the last one
    rows = {(row.seed, row.t): row for row in fed.rows if row.seed in ran}  # a step seen twice (the collector's
    return records, list(rows.values())                                     # first call) counts once, the last


def format_closed_loop(records, rows, bins=((0, 1), (1, 20), (20, 60), (60, 120), (120, 10**9)),
                       body: str | None = None) -> str:
    """A markdown table: the readout's mean position error (cm) per range of env steps, over the
    successful and the failed episodes separately; of the first object, or of ``body``
    (:attr:`ReadoutStep.by_body`).

    >>> from geoalign_rl.evaluation import EpisodeRecord
    >>> recs = [EpisodeRecord("t", 0, True, 3, 1.0, 0.1), EpisodeRecord("t", 1, False, 3, 0.0, 0.1)]
    >>> print(format_closed_loop(recs, [ReadoutStep(0, 0, 1.0), ReadoutStep(1, 0, 3.0), ReadoutStep(1, 30, 5.0)]))
    | env steps | all episodes (cm) | successes (cm) | failures (cm) | readout calls |
    | --- | ---: | ---: | ---: | ---: |
    | 0 | 2.00 | 1.00 | 3.00 | 2 |
    | 20-59 | 5.00 | - | 5.00 | 1 |
    >>> print(format_closed_loop(recs, [ReadoutStep(0, 0, 1.0, {"block": 0.5})], body="block").splitlines()[-1])
    | 0 | 0.50 | 0.50 | - | 1 |
    """
    if body is not None:
        missing = sorted({r.seed for r in rows if body not in r.by_body})
        if missing:
            known = sorted({b for r in rows for b in r.by_body})
            raise ValueError(f"body={body!r} is not among the recorded objects {known} (seeds {missing[:5]})")
    success = {r.seed: r.success for r in records}
    lines = ["| env steps | all episodes (cm) | successes (cm) | failures (cm) | readout calls |",
             "| --- | ---: | ---: | ---: | ---: |"]

    def mean(values):
        return f"{sum(values) / len(values):.2f}" if values else "-"

    def error(r):
        return r.error_cm if body is None else r.by_body[body]

    for lo, hi in bins:
        sel = [r for r in rows if lo <= r.t < hi]
        if not sel:
            continue
        label = f"{lo}" if hi == lo + 1 else (f"{lo}+" if hi >= 10**9 else f"{lo}-{hi - 1}")
        lines.append(f"| {label} | {mean([error(r) for r in sel])} | "
                     f"{mean([error(r) for r in sel if success.get(r.seed)])} | "
                     f"{mean([error(r) for r in sel if not success.get(r.seed)])} | {len(sel)} |")
    return "\n".join(lines)
