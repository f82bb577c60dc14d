"""Does an image policy read its images, or copy its proprioceptive state? An open-loop check on demos.

A behavior-cloned policy can reach a low open-loop action error without ever locating the object:
in a scripted demonstration the arm's joint state at step ``t`` already says where the arm is heading
(it is part-way along the path to the object), so "continue the path the state is on" predicts the
next chunk well on demonstrations, and fails in closed loop, where nothing corrects a first move
toward the wrong place (the *copycat* problem of behavior cloning with proprioception, Wen et al.,
NeurIPS 2020). :func:`state_reliance` measures it without a simulator. Held-out demonstrations are
paired (``i`` with the next one, ``j``: another object pose); at the same episode time ``t`` the
policy sees the images of ``i`` with the joint state of ``j``, and the table says which episode's
demonstrated chunk its prediction lands on:

==============  =================================================================================
column          meaning (mean ``|.|`` over the unpadded chunk steps and action dims, action units)
==============  =================================================================================
``own_error``   prediction from episode ``i``'s own observation vs ``i``'s chunk: the open-loop error
``spread``      ``i``'s chunk vs ``j``'s: how much the two object poses change the chunk
``to_images``   prediction from (images ``i``, state ``j``) vs ``i``'s chunk
``to_state``    the same prediction vs ``j``'s chunk
``pose_cm``     a policy with an object-pose readout: its error (cm) on the object's position in ``i``
==============  =================================================================================

``own_error / spread`` at ``t = 0`` (every episode starts from the same joint state) is how much the
images tell the policy: near 1, the first chunk is as far from its own demonstration as from another
pose's, i.e. the images are not read. Later, ``to_state`` far below ``to_images`` means the chunk
follows the state's episode: the policy copies its state.

Measured (2026-12-17, AMD EPYC): the transfer_cube pixel policy of ``benchmarks/LADDER.md`` rung 2
(horizon 16, 12,000 steps, absolute targets, zero initial noise, 12% closed loop) has
``own_error / spread = 0.0140 / 0.0153`` at ``t = 0`` and, from ``t = 20`` on, ``to_state`` 0.004-0.010
against ``to_images`` 0.05-0.07.

Example:
    >>> from geoalign_rl.diagnostics.state_reliance import RelianceRow, format_reliance
    >>> row = RelianceRow(t=0, pairs=9, own_error=0.014, spread=0.015, to_images=0.014, to_state=0.018)
    >>> print(format_reliance([row]))
    |  t | pairs | own_error | spread | own/spread | to_images | to_state |
    | ---: | ---: | ---: | ---: | ---: | ---: | ---: |
    |  0 | 9 | 0.0140 | 0.0150 | 0.93 | 0.0140 | 0.0180 |
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from geoalign_rl import keys
from geoalign_rl.demos.sampling import ActionChunkSampler
from geoalign_rl.training.behavior_cloning import object_position_error_cm, split_object_pose

__all__ = ["RelianceRow", "state_reliance", "format_reliance"]

DEFAULT_TIMES = (0, 10, 20, 40, 80)


@dataclasses.dataclass(frozen=True)
class RelianceRow:
    """The means over the pairs of episodes long enough for time ``t`` (columns: module docstring)."""

    t: int
    pairs: int
    own_error: float
    spread: float
    to_images: float
    to_state: float
    pose_cm: float | None = None  # only for a policy with an object-pose readout


@torch.no_grad()
def state_reliance(actor, store, episodes: Sequence[int], times: Sequence[int] = DEFAULT_TIMES) -> list[RelianceRow]:
    """The table of the module docstring for the episode indices ``episodes`` of ``store``.

    ``actor`` is a GeoAlign actor with cameras. Episodes are paired within each task, each with the
    next one of the same task (the last with the first; two episodes make the pairs ``(a, b)`` and
    ``(b, a)``). Both predictions of a pair start the flow from the same initial noise (zeros, or one
    seeded Gaussian draw, as the config's ``initial_noise`` says). The actor decodes the mixed
    prediction's relative action dims against the state it was handed, ``j``'s (``to_state``); for
    ``to_images`` the same network output is decoded against ``i``'s state (the processor's
    ``encode_actions`` then ``decode_actions``), so a relative policy is not counted as following the
    state only because its output is added to it. ``own_error`` and
    ``to_images`` use ``i``'s unpadded steps, ``to_state`` ``j``'s, ``spread`` the steps both have.

    Raises:
        ValueError: the actor has no cameras, a task has fewer than 2 of ``episodes``, a time is
            negative, or no pair is long enough for any of ``times``.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    config = actor.config
    if not config.camera_names:
        raise ValueError("state_reliance needs an image policy: this actor has no cameras (a state-only policy)")
    times = sorted({int(t) for t in times})
    if not times or times[0] < 0:
        raise ValueError(f"times={times}: expected non-negative episode steps")
    info = {e.index: e for e in store.episodes}
    by_task: dict[str, list[int]] = {}
    for e in episodes:
        by_task.setdefault(info[int(e)].task, []).append(int(e))
    for task, group in by_task.items():
        if len(group) < 2:
            raise ValueError(f"episodes {group} of task {task!r}: expected at least 2 episodes of each task to pair")
    sampler = ActionChunkSampler(store, horizon=config.horizon, obs_keys=config.observation_keys(), episodes=list(info))
    noise_generator = torch.Generator().manual_seed(0)

    def predict(batch: TensorDictBase, noise: torch.Tensor) -> torch.Tensor:  # absolute chunk [T, H, A]
        batch = batch.exclude(keys.ACTION_CHUNK)
        batch.set(keys.FLOW_NOISE, noise)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(batch).get(keys.ACTION_CHUNK)

    def mean_abs(x: torch.Tensor, y: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:  # [T]
        valid = valid.unsqueeze(-1).expand_as(x)  # [T, H, A]
        return ((x - y).abs() * valid).sum((-1, -2)) / valid.sum((-1, -2)).clamp_min(1)

    readout = bool(config.object_pose_dim)
    sums = {t: torch.zeros(5 if readout else 4, dtype=torch.float64) for t in times}
    counts = dict.fromkeys(times, 0)
    processor = actor.processor
    for group in by_task.values():
        for i, j in zip(group, group[1:] + group[:1]):
            ts = torch.tensor([t for t in times if t < min(info[i].length, info[j].length)], dtype=torch.int64)
            if not ts.numel():
                continue
            # (an object-pose readout policy on an --oracle store: the oracle entries are not its input)
            bi = split_object_pose(sampler.sample_at(info[i].start + ts), config)
            pose_cm = object_position_error_cm(actor, bi, reduce=False) if readout else None  # [T]
            bi = bi.exclude(keys.OBJECT_POSE)
            bj = split_object_pose(sampler.sample_at(info[j].start + ts), config).exclude(keys.OBJECT_POSE)
            mixed = bi.clone()
            mixed.set(keys.STATE, bj.get(keys.STATE))  # the images of i, the joint state of j
            shape = (ts.numel(), config.horizon, config.action_dim)
            noise = (torch.zeros(shape) if config.initial_noise == "zeros"
                     else torch.randn(shape, generator=noise_generator))  # [T, H, A], the same for both
            s_i, s_j = bi.get(keys.STATE), bj.get(keys.STATE)
            own, cross = predict(bi, noise), predict(mixed, noise)  # cross: decoded against s_j
            cross_on_i = processor.decode_actions(processor.encode_actions(cross, s_j), s_i)  # the same output on s_i
            ai, aj = bi.get(keys.ACTION_CHUNK), bj.get(keys.ACTION_CHUNK)  # [T, H, A]
            pad_i, pad_j = bi.get(keys.ACTION_IS_PAD), bj.get(keys.ACTION_IS_PAD)  # [T, H]
            values = torch.stack([mean_abs(own, ai, ~pad_i), mean_abs(ai, aj, ~pad_i & ~pad_j),
                                  mean_abs(cross_on_i, ai, ~pad_i), mean_abs(cross, aj, ~pad_j),
                                  *([pose_cm] if readout else [])], -1)
            for k, t in enumerate(ts.tolist()):
                sums[t] += values[k].double()
                counts[t] += 1
    if not any(counts.values()):
        raise ValueError(f"times={times}: no pair of episodes is that long (shortest episode: "
                         f"{min(info[e].length for g in by_task.values() for e in g)} steps)")
    return [RelianceRow(t, counts[t], *(float(v) / counts[t] for v in sums[t])) for t in times if counts[t]]


def format_reliance(rows: Sequence[RelianceRow]) -> str:
    """The rows as a markdown table, with the ratio ``own_error / spread``."""
    pose = any(r.pose_cm is not None for r in rows)
    lines = ["|  t | pairs | own_error | spread | own/spread | to_images | to_state |" + (" pose_cm |" if pose else ""),
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |" + (" ---: |" if pose else "")]
    for r in rows:
        ratio = r.own_error / r.spread if r.spread > 0 else float("nan")
        lines.append(f"| {r.t:2d} | {r.pairs} | {r.own_error:.4f} | {r.spread:.4f} | {ratio:.2f} | "
                     f"{r.to_images:.4f} | {r.to_state:.4f} |" + (f" {r.pose_cm:.2f} |" if pose else ""))
    return "\n".join(lines)
