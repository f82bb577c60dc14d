"""A chunk actor run on one row of a batch at a time, so batching envs never changes a row's actions.

On a CPU the kernel a matrix product runs depends on its number of rows, and another kernel adds
the same terms in another order: in the tiny policy the outputs of the head's linear layers (a
``[1, 5]`` input against ``[2, 5]``) and of the semantic encoder's attention already differ in the
last bit, and its chunks for a row of a batch of two differ from its chunks for that row alone by up
to ~2e-7 (a batch of two and one of three agreed). The policy's initial noise is drawn from a generator
seeded by the episode's seed and the bytes of the raw state (:class:`~geoalign_rl.policy.actor.HeadStage`),
so one bit of difference in an action becomes another state, another noise, another episode.
:class:`RowwiseActor` gives every row the actor's call on a batch of one, what a single env gets:
``geoalign eval --num-envs N`` runs the episodes of ``--num-envs 1``, bit for bit, for any ``N``.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
    >>> from geoalign_rl import keys, make_policy
    >>> from geoalign_rl.policy.actor import tiny_config
    >>> actor = make_policy(tiny_config(), variant="rgb_only").eval()
    >>> views = {keys.image_key(c): torch.zeros(3, 3, 28, 28, dtype=torch.uint8) for c in actor.config.camera_names}
    >>> td = TensorDict({**views, keys.STATE: torch.randn(3, actor.config.state_dim)}, [3])
    >>> td[keys.INSTRUCTION] = "pick"
    >>> with set_exploration_type(ExplorationType.DETERMINISTIC):  # as evaluated: the state-seeded noise
    ...     rows = RowwiseActor(actor)(td.clone())[keys.ACTION_CHUNK]  # [3, H, A]
    ...     alone = [actor(td[i : i + 1].clone())[keys.ACTION_CHUNK][0] for i in range(3)]
    >>> all(torch.equal(rows[i], alone[i]) for i in range(3))
    True
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["RowwiseActor"]


class RowwiseActor(TensorDictModuleBase):
    """Runs ``actor`` on each row of a ``[B]`` batch alone and writes its outputs back, stacked.

    A batch of one (or an unbatched input) goes to ``actor`` unchanged; ``config`` is the actor's.
    """

    def __init__(self, actor: TensorDictModuleBase):
        super().__init__()
        self.actor = actor
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    @property
    def config(self) -> Any:
        """The actor's config (its horizon and chunk execution, which the chunk executors read)."""
        return self.actor.config

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims != 1 or tensordict.shape[0] <= 1:
            return self.actor(tensordict)
        # each row copied to memory of its own, as a single env's input is
        rows = [self.actor(tensordict[i : i + 1].clone()).select(*self.out_keys, strict=False)
                for i in range(tensordict.shape[0])]
        tensordict.update(torch.cat(rows, 0))
        return tensordict
