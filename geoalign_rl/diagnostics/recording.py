"""Rerun recordings (``.rrd``) of evaluation episodes: images, depth, attention, state, actions, reward.

:func:`record_episode` resets an env with one seed (through :data:`~geoalign_rl.keys.SEED`, like
:func:`geoalign_rl.evaluation.evaluate`), runs a GeoAlign actor built with ``keep_intermediates=True``
with the same execution as :class:`~geoalign_rl.policy.replanning.ReplanningPolicy` (a new chunk
every ``replan_every`` steps or, with ACT temporal ensembling, a chunk every step and the ensembled
action; deterministic noise from the actor's ``initial_noise``), so a recording of a seed replays the
evaluated episode, and logs every step on the ``step`` timeline:

====================================  ==========================================================
entity                                what
====================================  ==========================================================
``camera/<cam>/rgb``                  the camera's RGB (``rr.Image``)
``camera/<cam>/depth``                measured depth in metres, where the env gives it (``rr.DepthImage``)
``gep/<cam>/rgb``                     the RGB as the GEP branch sees it (its resize and crop)
``gep/<cam>/predicted_depth``         DA-V2 metric depth of the GEP backbone, same crop (on replans)
``gep/<cam>/measured_depth``          measured depth in that crop, for side-by-side comparison
``attention/<cam>/q<k>/h<j>``         aligner attention of query k, head j over the view, as a heat
                                      map blended on the GEP-cropped RGB (on replans)
``attention/weights``                 the raw attention ``[heads, K, V, h, w]`` (``rr.Tensor``)
``state``                             the proprioceptive state (``rr.Scalars``)
``action/chunk``                      the predicted chunk ``[H, A]`` (``rr.Tensor``, on replans)
``action/executed``                   the action executed this step (``rr.Scalars``)
``reward``, ``success``               of the step that led to this observation (``rr.Scalars``)
====================================  ==========================================================

The recording is written to a temporary file and moved into place when the episode ends. Open it
with ``rerun FILE.rrd``; check it with ``rerun rrd verify FILE.rrd``. Usage::

    actor = load_policy("runs/policy/policy", keep_intermediates=True)
    env = make_env("aloha/plate_top", depth=True, **actor.config.env_options())  # its cameras, zoom, oracle state
    record_episode(env, actor, "runs/rec/plate_top_seed0.rrd", seed=0)
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from geoalign_rl import keys
from geoalign_rl.atomic import atomic_file
from geoalign_rl.models.preprocess import IMAGENET_MEAN, IMAGENET_STD, preprocess_depth, preprocess_images
from geoalign_rl.policy.actor import GeoAlignActor
from geoalign_rl.policy.replanning import TemporalEnsemble

__all__ = ["RecordedEpisode", "record_episode", "predicted_depth", "gep_view", "attention_overlay"]


@dataclass(frozen=True)
class RecordedEpisode:
    """What :func:`record_episode` wrote."""

    path: str  # the .rrd file
    seed: int  # the seed the episode was reset with
    steps: int  # env steps taken
    success: bool  # the success condition held at some step
    episode_return: float  # sum of rewards
    replans: int  # actor queries (chunks predicted)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def gep_view(images: torch.Tensor, size: int) -> torch.Tensor:
    """RGB ``[V, 3, H, W]`` -> uint8 ``[V, size, size, 3]``: the GEP branch's resize and crop, for display.

    >>> gep_view(torch.zeros(2, 3, 20, 30, dtype=torch.uint8), 14).shape
    torch.Size([2, 14, 14, 3])
    """
    x = preprocess_images(images, size)  # [V, 3, S, S] ImageNet-normalised
    mean = x.new_tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = x.new_tensor(IMAGENET_STD).view(3, 1, 1)
    rgb = ((x * std + mean) * 255.0).round().clamp(0, 255).to(torch.uint8)  # [V, 3, S, S]
    return rgb.permute(0, 2, 3, 1)  # [V, S, S, 3]


@torch.no_grad()
def predicted_depth(actor: GeoAlignActor, images: torch.Tensor) -> torch.Tensor:
    """The GEP backbone's (DA-V2) metric depth of RGB ``[V, 3, H, W]`` -> ``[V, S, S]`` metres, S = GEP input size.

    Raises:
        ValueError: the actor has no GEP branch (``rgb_only``).
    """
    if keys.GEP_STAGE not in actor.module:
        raise ValueError(f"variant {actor.config.variant!r} has no GEP branch: no predicted depth to show")
    encoder = actor.stage(keys.GEP_STAGE).encoder
    device = next(encoder.backbone.parameters()).device
    x = preprocess_images(images.to(device), encoder.config.image_size)  # [V, 3, S, S]
    return encoder.backbone(x).float().cpu()  # [V, S, S]


def attention_overlay(rgb: np.ndarray, attention: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    """Blends a heat map ``[h, w]`` (upsampled, nearest) onto uint8 RGB ``[S, S, 3]`` -> uint8 ``[S, S, 3]``.

    >>> attention_overlay(np.zeros((4, 4, 3), np.uint8), np.eye(2)).shape
    (4, 4, 3)
    """
    import matplotlib

    S0, S1 = rgb.shape[:2]
    a = np.asarray(attention, dtype=np.float64)
    a = (a - a.min()) / (a.max() - a.min() + 1e-12)  # [h, w] in [0, 1]
    rows = np.minimum((np.arange(S0) * a.shape[0]) // S0, a.shape[0] - 1)
    cols = np.minimum((np.arange(S1) * a.shape[1]) // S1, a.shape[1] - 1)
    heat = matplotlib.colormaps["inferno"](a[rows][:, cols])[..., :3] * 255.0  # [S, S, 3]
    return ((1 - alpha) * rgb.astype(np.float64) + alpha * heat).round().clip(0, 255).astype(np.uint8)


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def record_episode(
    env: EnvBase,
    actor: GeoAlignActor,
    path: str | os.PathLike,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    replan_every: int | None = None,
    ensemble_decay: float | None = None,
    application_id: str = "geoalign",
) -> RecordedEpisode:
    """Runs one episode of ``actor`` on ``env`` from ``seed`` and writes a rerun recording to ``path``.

    Args:
        env: an unbatched TorchRL env of this package (``make_env(task, depth=True)`` adds measured depth).
        actor: a :class:`GeoAlignActor` built with ``keep_intermediates=True`` (for ``GEO_ATTENTION``).
        path: the ``.rrd`` file to write (parent folders are made).
        seed: the episode's seed.
        max_steps: cap on steps (default: until the env reports done).
        replan_every: actions executed per chunk (default: ``actor.config.replan_every``); with
            ensembling the geometry and attention are logged every ``replan_every`` steps.
        ensemble_decay: ACT temporal ensembling (default: ``actor.config.ensemble_decay``; ``None``
            there executes chunks).
        application_id: the rerun application id.
    """
    import rerun as rr

    cfg = actor.config
    if len(env.batch_size) > 0:
        raise ValueError(f"env batch_size={tuple(env.batch_size)} is invalid: record_episode needs an unbatched env")
    replan_every = cfg.replan_every if replan_every is None else int(replan_every)
    if not 1 <= replan_every <= cfg.horizon:
        raise ValueError(f"replan_every={replan_every} is invalid: expected an integer in [1, horizon={cfg.horizon}]")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps={max_steps} is invalid: expected None or >= 1")
    decay = getattr(cfg, "ensemble_decay", None) if ensemble_decay is None else float(ensemble_decay)
    if decay is not None and not math.isfinite(decay):
        raise ValueError(f"ensemble_decay={decay} is invalid: expected None (no ensembling) or a finite decay")
    ensemble = None if decay is None else TemporalEnsemble(actor, decay)
    cams = list(cfg.camera_names)
    has_gep = keys.GEP_STAGE in actor.module
    gep_size = actor.stage(keys.GEP_STAGE).encoder.config.image_size if has_gep else None

    path = Path(path)
    with atomic_file(path) as tmp:  # no half-written recording is left behind
        rec = rr.RecordingStream(application_id, recording_id=path.stem)
        rec.save(tmp)
        steps, replans, ret, success = 0, 0, 0.0, False
        chunk = None
        try:
            # the keyword reaches the base env through a TransformedEnv too (which drops a keys.SEED entry)
            td = env.reset(TensorDict({keys.SEED: torch.tensor([int(seed)])}, []), seed=int(seed))
            with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
                while max_steps is None or steps < max_steps:
                    rec.set_time("step", sequence=steps)
                    images = torch.stack([td.get(keys.image_key(c)) for c in cams])  # [V, 3, H, W]
                    for v, c in enumerate(cams):
                        rec.log(f"camera/{c}/rgb", rr.Image(_np(images[v].permute(1, 2, 0))))
                        depth = td.get(keys.depth_key(c), None)
                        if depth is not None:
                            rec.log(f"camera/{c}/depth", rr.DepthImage(_np(depth.float()), meter=1.0))
                    rec.log("state", rr.Scalars(_np(td.get(keys.STATE).float())))
                    if ensemble is not None or steps % replan_every == 0:
                        out = actor(td.clone())
                        chunk = out.get(keys.ACTION_CHUNK)  # [H, A]
                        replans += 1
                        rec.log("action/chunk", rr.Tensor(_np(chunk), dim_names=["step", "action_dim"]))
                        if has_gep and steps % replan_every == 0:
                            _log_geometry(rec, rr, actor, out, images, cams, gep_size)
                    if ensemble is not None:  # the chunk of every step, ensembled as in evaluation
                        action = ensemble.add(chunk[None], torch.tensor([steps == 0]))[0]  # [A]
                    else:
                        action = chunk[steps % replan_every]  # [A]
                    rec.log("action/executed", rr.Scalars(_np(action)))
                    td.set(keys.ACTION, action.clone())
                    td = env.step(td)
                    nxt = td.get(keys.NEXT)
                    reward = float(nxt.get(keys.REWARD).sum())
                    hit = bool(nxt.get(keys.SUCCESS).any())
                    ret += reward
                    success |= hit
                    steps += 1
                    rec.set_time("step", sequence=steps)
                    rec.log("reward", rr.Scalars(reward))
                    rec.log("success", rr.Scalars(float(hit)))
                    done = bool(nxt.get(keys.DONE).any())
                    td = step_mdp(td)
                    if done:
                        break
        finally:
            rec.disconnect()
    return RecordedEpisode(str(path), int(seed), steps, success, ret, replans)


def _log_geometry(rec, rr, actor: GeoAlignActor, out: TensorDictBase, images, cams, size: int) -> None:
    """Predicted depth, GEP-cropped RGB and measured depth, and attention overlays for one replan step."""
    pred = predicted_depth(actor, images)  # [V, S, S]
    view = _np(gep_view(images, size))  # [V, S, S, 3]
    attn = out.get(keys.GEO_ATTENTION, None)  # [heads, K, V, h, w]
    if attn is None:
        raise KeyError(f"{keys.GEO_ATTENTION} is missing from the actor's output: build it with keep_intermediates=True")
    attn = _np(attn.float())
    rec.log("attention/weights", rr.Tensor(attn, dim_names=["head", "query", "view", "row", "col"]))
    for v, c in enumerate(cams):
        rec.log(f"gep/{c}/rgb", rr.Image(view[v]))
        rec.log(f"gep/{c}/predicted_depth", rr.DepthImage(_np(pred[v]), meter=1.0))
        depth = out.get(keys.depth_key(c), None)
        if depth is not None:
            rec.log(f"gep/{c}/measured_depth", rr.DepthImage(_np(preprocess_depth(depth[None].float(), size)[0]), meter=1.0))
        for k in range(attn.shape[1]):
            for j in range(attn.shape[0]):
                rec.log(f"attention/{c}/q{k}/h{j}", rr.Image(attention_overlay(view[v], attn[j, k, v])))
