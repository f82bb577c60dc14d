"""The noise policy of DSRL and the frozen GeoAlign actor it steers.

* :class:`FrozenBase` holds a trained :class:`~geoalign_rl.policy.actor.GeoAlignActor` in eval
  mode with every parameter frozen, and exposes its two halves: :meth:`FrozenBase.features` (the
  conditioning stages, once per chunk, plus the pooled :data:`~geoalign_rl.keys.LATENT_OBSERVATION`)
  and :meth:`FrozenBase.chunk` (flow head + postprocessor from a given initial noise).
* :func:`make_latent_actor`: a TorchRL ``ProbabilisticActor`` with a ``TanhNormal`` over the
  flattened noise ``[H * A]`` in ``[-bound, bound]``; :func:`make_qvalue` and :func:`make_value`
  are its critics (SAC, PPO).
* :class:`FinetunedActor`: the base actor driven by the noise policy; an ``ACTION_CHUNK`` actor
  with ``.config`` that :class:`~geoalign_rl.policy.replanning.ReplanningPolicy` and
  :func:`~geoalign_rl.evaluation.evaluate` run like the base actor.

**The latent observation** is ``[state_normalized; mean(valid Z_vlm); mean(Z_geo)]``
(``state_dim + d_v`` for ``rgb_only``, ``+ d_v`` more with geometry). It is what the frozen policy
itself conditions on, so the noise policy sees the scene as the flow head does, at the cost of one
pass of the frozen encoders that the chunk needs anyway (the features are computed once per chunk
and reused by the head). A trainable image encoder would be far slower to train on CPU, and raw
pixels would make the replay buffer large; pooled tokens keep each transition a few hundred floats.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> base = FrozenBase(make_policy(tiny_config(), variant="rgb_only"))
    >>> base.obs_dim, base.latent_dim
    (21, 12)
    >>> actor = make_latent_actor(base.obs_dim, base.latent_dim, bound=1.5, hidden=8, layers=1)
    >>> policy = FinetunedActor(base, actor)
    >>> td = TensorDict({keys.image_key(c): torch.zeros(2, 3, 28, 28, dtype=torch.uint8) for c in ("cam_a", "cam_b")}, [2])
    >>> td[keys.STATE] = torch.zeros(2, 5)
    >>> td[keys.INSTRUCTION] = "pick"
    >>> policy(td)[keys.ACTION_CHUNK].shape
    torch.Size([2, 4, 3])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from geoalign_rl import keys
from geoalign_rl.policy.actor import GeoAlignActor

__all__ = ["FrozenBase", "FeaturePooling", "make_latent_actor", "make_qvalue", "make_value", "FinetunedActor", "LOC", "SCALE"]

LOC, SCALE = "loc", "scale"  # the noise policy's TanhNormal parameters (TorchRL's conventional names)


class FeaturePooling(nn.Module):
    """``[s; mean of valid Z_vlm; mean of Z_geo]``: the frozen policy's features as one vector."""

    def forward(self, state: torch.Tensor, vlm_tokens: torch.Tensor, vlm_mask: torch.Tensor,
                geo_tokens: torch.Tensor | None = None) -> torch.Tensor:
        w = vlm_mask.to(vlm_tokens.dtype).unsqueeze(-1)  # [*B, L, 1]
        vlm = (vlm_tokens * w).sum(-2) / w.sum(-2).clamp_min(1.0)  # [*B, d_v]
        parts = [state, vlm]  # [*B, S], [*B, d_v]
        if geo_tokens is not None:
            parts.append(geo_tokens.mean(-2))  # [*B, d_v]
        return torch.cat(parts, dim=-1)  # [*B, D]


class FrozenBase(nn.Module):
    """A trained GeoAlign actor, frozen: eval mode, ``requires_grad=False``, run without gradients.

    Args:
        actor: the base actor (built without ``keep_intermediates``; its stages are called one by one).
    """

    def __init__(self, actor: GeoAlignActor):
        super().__init__()
        self.actor = actor.eval().requires_grad_(False)
        cfg = actor.config
        self.config = cfg
        self.horizon, self.action_dim = cfg.horizon, cfg.action_dim
        self.latent_dim = cfg.horizon * cfg.action_dim
        self.uses_geometry = cfg.uses_geometry()
        # The head's state input: the normalized state, then the predicted object poses with a readout.
        self.obs_dim = cfg.state_dim + cfg.object_pose_dim + cfg.d_v * (2 if self.uses_geometry else 1)
        self.pooling = FeaturePooling()
        self.feature_keys = [actor.head_state_key, keys.VLM_TOKENS, keys.VLM_MASK] + ([keys.GEO_TOKENS] if self.uses_geometry else [])

    def train(self, mode: bool = True) -> "FrozenBase":
        """Always stays in eval mode (dropout off), whatever the caller asks."""
        return super().train(False)

    @torch.no_grad()
    def features(self, td: TensorDictBase) -> TensorDictBase:
        """Runs the conditioning stages on ``td``; writes the head's inputs (``feature_keys``) and
        ``LATENT_OBSERVATION [*B, D]`` into it (other intermediates are dropped)."""
        work = td.select(*self.actor.in_keys, strict=False)
        for stage in self.actor.conditioning_stages():
            stage(work)
        features = [work.get(k) for k in self.feature_keys]
        for key, value in zip(self.feature_keys, features):
            td.set(key, value)
        td.set(keys.LATENT_OBSERVATION, self.pooling(*features))
        return td

    @torch.no_grad()
    def chunk(self, td: TensorDictBase, latent_action: torch.Tensor) -> torch.Tensor:
        """The chunk ``[*B, H, A]`` from ``latent_action [*B, H * A]`` on features from :meth:`features`."""
        noise = latent_action.reshape(*latent_action.shape[:-1], self.horizon, self.action_dim)  # [*B, H, A]
        sub = td.select(*self.feature_keys, keys.STATE)
        sub.set(keys.FLOW_NOISE, noise)
        self.actor.module[keys.HEAD_STAGE](sub)
        self.actor.module[keys.POSTPROCESS_STAGE](sub)
        return sub.get(keys.ACTION_CHUNK)


def _mlp(in_features: int, out_features: int, hidden: int, layers: int, layer_norm: bool) -> MLP:
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden] * layers,
               activation_class=nn.ReLU, norm_class=nn.LayerNorm if layer_norm else None,
               norm_kwargs={"normalized_shape": hidden} if layer_norm else None)


def make_latent_actor(obs_dim: int, latent_dim: int, *, bound: float, hidden: int = 256, layers: int = 2,
                      layer_norm: bool = True, return_log_prob: bool = False) -> ProbabilisticActor:
    """``LATENT_OBSERVATION [D] -> LATENT_ACTION [latent_dim]``: a TanhNormal squashed to ``[-bound, bound]``.

    Under a deterministic exploration type (evaluation) it returns the distribution's deterministic
    sample (the squashed mean); under ``RANDOM`` it samples.
    """
    net = nn.Sequential(_mlp(obs_dim, 2 * latent_dim, hidden, layers, layer_norm), NormalParamExtractor())
    module = TensorDictModule(net, in_keys=[keys.LATENT_OBSERVATION], out_keys=[LOC, SCALE])
    spec = Bounded(-bound, bound, shape=(latent_dim,), dtype=torch.float32)
    return ProbabilisticActor(
        module, in_keys=[LOC, SCALE], out_keys=[keys.LATENT_ACTION], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": -bound, "high": bound}, return_log_prob=return_log_prob,
    )


class _QNet(nn.Module):
    """``Q(o, z)``: an MLP on the concatenated latent observation and latent action."""

    def __init__(self, mlp: MLP):
        super().__init__()
        self.mlp = mlp

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([obs, action], dim=-1))  # [*B, 1]


def make_qvalue(obs_dim: int, latent_dim: int, *, hidden: int = 256, layers: int = 2, layer_norm: bool = True) -> ValueOperator:
    """``(LATENT_OBSERVATION, LATENT_ACTION) -> state_action_value [1]`` (SAC's critic)."""
    net = _QNet(_mlp(obs_dim + latent_dim, 1, hidden, layers, layer_norm))
    return ValueOperator(net, in_keys=[keys.LATENT_OBSERVATION, keys.LATENT_ACTION], out_keys=["state_action_value"])


def make_value(obs_dim: int, *, hidden: int = 256, layers: int = 2, layer_norm: bool = True) -> ValueOperator:
    """``LATENT_OBSERVATION -> state_value [1]`` (PPO's critic)."""
    return ValueOperator(_mlp(obs_dim, 1, hidden, layers, layer_norm), in_keys=[keys.LATENT_OBSERVATION])


class FinetunedActor(TensorDictModuleBase):
    """The frozen base actor whose initial flow noise comes from a learned noise policy.

    Reads what the base actor reads and writes ``ACTION_CHUNK``; ``config`` is the base config,
    so :class:`~geoalign_rl.policy.replanning.ReplanningPolicy` wraps it like a ``GeoAlignActor``.
    Evaluate it under ``ExplorationType.DETERMINISTIC`` (what :func:`~geoalign_rl.evaluation.evaluate`
    uses) to run the noise policy's squashed mean.
    """

    def __init__(self, base: FrozenBase, latent_actor: ProbabilisticActor):
        super().__init__()
        self.base = base
        self.latent_actor = latent_actor
        self.config = base.config
        self.in_keys = list(base.actor.in_keys)
        self.out_keys = [keys.ACTION_CHUNK]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        work = self.base.features(tensordict.select(*self.in_keys, strict=False))
        with torch.no_grad():
            self.latent_actor(work)
        tensordict.set(keys.ACTION_CHUNK, self.base.chunk(work, work.get(keys.LATENT_ACTION)))
        return tensordict
