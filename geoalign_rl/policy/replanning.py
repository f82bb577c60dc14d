"""One action per environment step from predicted chunks, with receding-horizon replanning.

:class:`ReplanningPolicy` wraps TorchRL's :class:`~torchrl.modules.MultiStepActorWrapper`: the actor
predicts an ``ACTION_CHUNK`` of ``H`` steps, the wrapper writes one ``ACTION`` per step from its cache
and re-queries the actor every ``replan_every`` steps, and immediately for the sub-environments
that were just reset (read from ``is_init``, so the environment needs
:class:`~torchrl.envs.transforms.InitTracker`); the other sub-environments keep their chunk.

TorchRL 0.14.1's wrapper mishandles unbatched (0-d) tensordicts: it indexes the tensordict with a
0-d mask, which adds a spurious batch dimension to the chunk and action. This wrapper runs
unbatched inputs as a batch of one and removes that dimension again.

Only the chunk cache is refreshed on partial replans (the wrapper's design): other actor outputs
(such as intermediates) are not kept, so build the actor without ``keep_intermediates``.

**Temporal ensembling** (ACT, Zhao et al. 2023): with ``ensemble_decay=k`` (or the config's
``ensemble_decay``) the actor is queried at every step and the action executed at step ``t`` is the
weighted mean of what every chunk still covering ``t`` predicted for it, the chunk made at step ``s``
weighing ``exp(-k s)``: with ``k > 0`` older predictions weigh more, as in ACT (``k = 0.01`` there),
with ``k < 0`` newer ones (less lag). A sub-env that was just reset starts with an empty ensemble.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> cfg = tiny_config()
    >>> policy = ReplanningPolicy(make_policy(cfg, variant="rgb_only"))
    >>> td = TensorDict({keys.image_key(c): torch.zeros(3, 28, 28, dtype=torch.uint8) for c in cfg.camera_names}, [])
    >>> td[keys.STATE] = torch.zeros(cfg.state_dim)
    >>> td[keys.INSTRUCTION] = "pick"
    >>> td["is_init"] = torch.ones(1, dtype=torch.bool)
    >>> policy(td)[keys.ACTION].shape  # unbatched in, unbatched out
    torch.Size([3])
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.modules import MultiStepActorWrapper

from geoalign_rl import keys
from geoalign_rl.policy.actor import GeoAlignActor

__all__ = ["ReplanningPolicy", "TemporalEnsemble", "MAX_ENSEMBLE_EXPONENT"]

# The largest |k| (H - 1) of an ensemble decay: the oldest chunk weighs up to exp(k (H - 1)) times the
# newest, and float32 overflows near exp(88).
MAX_ENSEMBLE_EXPONENT = 60.0


class ReplanningPolicy(TensorDictModuleBase):
    """Executes chunks of a :class:`GeoAlignActor` one action per step, replanning every ``replan_every``.

    Args:
        actor: the chunk-predicting actor.
        replan_every: actions executed from a chunk before the actor is queried again
            (default: ``actor.config.replan_every``); ``1`` is closed loop, ``H`` open loop.
        init_key: the reset marker written by ``InitTracker``.
    """

    def __init__(self, actor: GeoAlignActor, replan_every: int | None = None, init_key: str = "is_init",
                 ensemble_decay: float | None = None):
        super().__init__()
        horizon = actor.config.horizon
        replan_every = actor.config.replan_every if replan_every is None else int(replan_every)
        if not 1 <= replan_every <= horizon:
            raise ValueError(f"replan_every={replan_every} is invalid: expected an integer in [1, horizon={horizon}]")
        ensemble_decay = getattr(actor.config, "ensemble_decay", None) if ensemble_decay is None else float(ensemble_decay)
        if ensemble_decay is not None and not (math.isfinite(ensemble_decay)
                                               and abs(ensemble_decay) * (horizon - 1) <= MAX_ENSEMBLE_EXPONENT):
            raise ValueError(f"ensemble_decay={ensemble_decay} is invalid: expected None (no ensembling) or a decay "
                             f"with |k| (horizon - 1) <= {MAX_ENSEMBLE_EXPONENT} (> 0: older chunks weigh more, as in "
                             "ACT; < 0: newer ones)")
        self.ensemble = None if ensemble_decay is None else TemporalEnsemble(actor, ensemble_decay, init_key)
        self.replan_every = 1 if self.ensemble is not None else replan_every
        self.wrapper = MultiStepActorWrapper(
            actor,
            n_steps=horizon,
            action_keys=[keys.ACTION],
            chunk_keys=[keys.ACTION_CHUNK],
            init_key=init_key,
            replan_interval=replan_every,
        )
        self.in_keys = self.wrapper.in_keys
        self.out_keys = self.wrapper.out_keys

    @property
    def actor(self) -> GeoAlignActor:
        """The wrapped chunk actor."""
        return self.wrapper.actor

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        step = self.wrapper if self.ensemble is None else self.ensemble
        if tensordict.batch_dims > 0:
            return step(tensordict)
        batched = step(tensordict.unsqueeze(0))  # [1]: avoid the wrapper's 0-d indexing
        tensordict.update(batched.squeeze(0).select(*self.out_keys, strict=False))
        return tensordict


class TemporalEnsemble(TensorDictModuleBase):
    """ACT's temporal ensembling of a chunk actor over a batch ``[B]`` of envs (see the module docstring).

    Keeps, per env, the weighted sum of the predictions for each of the next ``H`` steps
    (``[B, H, A]``) and their total weight (``[B, H]``), emptied where ``init_key`` is True. Weights
    are relative to the newest chunk (weight 1): every step the older ones are scaled by ``exp(k)``,
    which keeps ``exp(-k s)`` ratios between chunks and stays below ``max(1, exp(k (H - 1)))``. ACT's ``k > 0``
    weighs the older chunks more (smooth, but a chunk made ``H - 1`` steps ago counts nearly as much
    as the newest at ``k = 0.01``); ``k < 0`` weighs the newer ones more (less lag).
    """

    def __init__(self, actor: GeoAlignActor, decay: float, init_key: str = "is_init"):
        super().__init__()
        self.actor = actor
        self.decay = float(decay)
        self.init_key = init_key
        self.in_keys = [*actor.in_keys, init_key]
        self.out_keys = [keys.ACTION]
        self._sum: torch.Tensor | None = None  # [B, H, A]
        self._weight: torch.Tensor | None = None  # [B, H]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        (B,) = tensordict.batch_size
        chunk = self.actor(tensordict.copy()).get(keys.ACTION_CHUNK)  # [B, H, A]
        tensordict.set(keys.ACTION, self.add(chunk, tensordict.get(self.init_key).reshape(B)))
        return tensordict

    def add(self, chunk: torch.Tensor, is_init: torch.Tensor) -> torch.Tensor:
        """Adds the chunks ``[B, H, A]`` predicted at this step; returns the actions to execute ``[B, A]``.

        ``is_init [B]`` (bool) empties the ensemble of the sub-envs that were just reset.
        """
        B, H, A = chunk.shape
        if self._sum is None or self._sum.shape[0] != B:
            self._sum, self._weight = chunk.new_zeros(B, H, A), chunk.new_zeros(B, H)
        keep = (~is_init.reshape(B)).to(chunk.dtype) * math.exp(self.decay)  # [B]
        self._sum = self._sum * keep[:, None, None] + chunk  # [B, H, A]
        self._weight = self._weight * keep[:, None] + 1.0  # [B, H]
        action = self._sum[:, 0] / self._weight[:, :1]  # [B, A]
        self._sum = torch.cat([self._sum[:, 1:], chunk.new_zeros(B, 1, A)], dim=1)  # [B, H, A] one step on
        self._weight = torch.cat([self._weight[:, 1:], chunk.new_zeros(B, 1)], dim=1)  # [B, H]
        return action
