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

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.modules import MultiStepActorWrapper

from geoalign_rl import keys
from geoalign_rl.policy.actor import GeoAlignActor

__all__ = ["ReplanningPolicy"]


class ReplanningPolicy(TensorDictModuleBase):
    """Executes chunks of a :class:`GeoAlignActor` one action per step, replanning every ``replan_every``.

    Args:
        actor: the chunk-predicting actor.
        replan_every: actions executed from a chunk before the actor is queried again
            (default: ``actor.config.replan_every``); ``1`` is closed loop, ``H`` open loop.
        init_key: the reset marker written by ``InitTracker``.
    """

    def __init__(self, actor: GeoAlignActor, replan_every: int | None = None, init_key: str = "is_init"):
        super().__init__()
        horizon = actor.config.horizon
        replan_every = actor.config.replan_every if replan_every is None else int(replan_every)
        if not 1 <= replan_every <= horizon:
            raise ValueError(f"replan_every={replan_every} is invalid: expected an integer in [1, horizon={horizon}]")
        self.replan_every = replan_every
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
        if tensordict.batch_dims > 0:
            return self.wrapper(tensordict)
        batched = self.wrapper(tensordict.unsqueeze(0))  # [1]: avoid the wrapper's 0-d indexing
        tensordict.update(batched.squeeze(0).select(*self.out_keys, strict=False))
        return tensordict
