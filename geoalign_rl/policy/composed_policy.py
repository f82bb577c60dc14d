"""``ComposedPolicy``: perception, then control, as one policy.

A *reader* (a pixel policy trained with an object-pose readout, ``--object-pose-readout``) predicts the
task objects' poses from the camera images; a *controller* (a state-only policy of the learning
ladder's rung 1, trained on the oracle state ``[joint state; true poses]``) predicts the action chunk
from the joint state and those predicted poses. The reader's own head is not run. This is how rung 2
reached 90% on ``aloha/transfer_cube`` (``benchmarks/LADDER.md``, "Perception, then control"), and
how rung 3 composes the DART controllers of ``benchmarks/ladder_policies`` with per-task readouts.

The composition is deployed as any actor: its :attr:`ComposedPolicy.config` is the reader's interface
(cameras, image size, the joint state without poses: what the env must serve) with the controller's
chunk execution (horizon, replanning, initial noise, ensembling), so ``ReplanningPolicy``, the TorchRL
collector and ``geoalign eval`` run it unchanged. :attr:`module` and :meth:`stage` are the reader's,
so the closed-loop readout diagnostics hook its pose stage as they hook a reader's.

A body the cameras see modulo a turn (a cube: 4-fold) has its yaw entries rewritten from the n-fold
harmonic before the controller reads them (``symmetric_yaw``, :class:`~geoalign_rl.policy.symmetric_yaw.SymmetricYaw`):
the readout can learn that harmonic, not the quaternion.

On disk it is a directory (``policy.checkpoint.save_composed``) holding both checkpoints whole,
``reader/`` and ``controller/``, and a ``config.json`` naming them with their weights' sha256 (and the
symmetric bodies, when the task has any).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> reader = make_policy(tiny_config(variant="rgb_only", object_pose_dim=3)).eval()
    >>> S = reader.config.state_dim
    >>> controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=S + 3,
    ...                                      oracle_state=True)).eval()
    >>> policy = ComposedPolicy(reader, controller)
    >>> policy.config.camera_names == reader.config.camera_names, policy.config.oracle_state
    (True, False)
    >>> td = TensorDict({keys.image_key(c): torch.zeros(3, 28, 28, dtype=torch.uint8)
    ...                  for c in reader.config.camera_names}, [])
    >>> td[keys.STATE], td[keys.INSTRUCTION] = torch.zeros(S), "pick"
    >>> policy(td)[keys.ACTION_CHUNK].shape                 # [horizon, action_dim], the controller's
    torch.Size([4, 3])
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from geoalign_rl import keys
from geoalign_rl.policy.config import GeoAlignConfig
from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

__all__ = ["ComposedPolicy", "CHUNK_FIELDS"]

# The config fields the composition takes from the controller: how its chunks are sampled and executed.
CHUNK_FIELDS = ("horizon", "replan_every", "initial_noise", "ensemble_decay")


class ComposedPolicy(TensorDictModuleBase):
    """``images, state [S] -> action chunk [H, A]``: the controller's chunk for ``[state; reader's poses]``.

    Args:
        reader: a :class:`~geoalign_rl.policy.actor.GeoAlignActor` with an object-pose readout.
        controller: a state-only oracle policy of the same task whose state is the reader's joint state
            followed by the poses the readout predicts (``state_dim == reader's state_dim +
            object_pose_dim``), without the TCP entries, and the same action dim.
        symmetric_yaw: rewrites the yaw entries of the bodies seen modulo a turn (``None``: none).
    """

    def __init__(self, reader: Any, controller: Any, symmetric_yaw: SymmetricYaw | None = None):
        super().__init__()
        if isinstance(reader, ComposedPolicy) or isinstance(controller, ComposedPolicy):
            raise ValueError("a composed policy's reader and controller are single policies: got a composed one")
        if keys.POSE_STAGE not in reader.module:
            raise ValueError("a composed policy needs a reader with an object-pose readout (trained with "
                             "--object-pose-readout): this one has no pose stage")
        r, c = reader.config, controller.config
        want = r.state_dim + r.object_pose_dim
        if not c.oracle_state or c.oracle_tcp or c.state_dim != want:
            raise ValueError(f"the controller reads a {c.state_dim}-D state (oracle_state={c.oracle_state}, "
                             f"oracle_tcp={c.oracle_tcp}): expected an oracle-state policy of {want} entries (the "
                             "reader's joint state and poses, no TCP)")
        if c.action_dim != r.action_dim:
            raise ValueError(f"the controller's action_dim is {c.action_dim}: expected the reader's {r.action_dim} "
                             "(both policies must come from the same task)")
        if symmetric_yaw is not None and len(symmetric_yaw.layout) != r.object_pose_dim:
            raise ValueError(f"symmetric_yaw names {len(symmetric_yaw.layout)} pose entries: expected the reader's "
                             f"object_pose_dim {r.object_pose_dim}")
        self.reader, self.controller, self.symmetric_yaw = reader, controller, symmetric_yaw
        self.in_keys = list(reader.in_keys)
        self.out_keys = [keys.ACTION_CHUNK]

    @property
    def config(self) -> GeoAlignConfig:
        """The reader's interface (what the env serves) with the controller's chunk execution (:data:`CHUNK_FIELDS`)."""
        return self.reader.config.replace(**{f: getattr(self.controller.config, f) for f in CHUNK_FIELDS})

    @property
    def label(self) -> str:
        """What evaluation records call it: the reader's variant, then the controller."""
        return f"{self.reader.config.variant}_readout+controller"

    @property
    def module(self) -> nn.Module:
        """The reader's stages (its pose stage is the composition's perception)."""
        return self.reader.module

    def stage(self, name: str) -> nn.Module:
        """The plain ``nn.Module`` of the reader's stage ``name``."""
        return self.reader.stage(name)

    def set_inference(self, *, initial_noise: str | None = None, ensemble_decay: float | None = None,
                      replan_every: int | None = None) -> "ComposedPolicy":
        """Changes how the controller is deployed (its sampler's initial noise, its chunk execution); returns self."""
        self.controller.set_inference(initial_noise=initial_noise, ensemble_decay=ensemble_decay,
                                      replan_every=replan_every)
        return self

    def poses(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[*B, P]``: the reader's predicted poses (denormalized, symmetric yaws made consistent) for the
        observation ``tensordict``: what the controller reads after the joint state."""
        td = tensordict.copy()
        for stage in self.reader.conditioning_stages():
            td = stage(td)
        poses = self.reader.stage(keys.POSE_STAGE).readout.denormalize(td.get(keys.OBJECT_POSE_NORMALIZED))  # [*B, P]
        return poses if self.symmetric_yaw is None else self.symmetric_yaw(poses)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        poses = self.poses(tensordict)  # [*B, P]
        state = tensordict.get(keys.STATE)  # [*B, S]
        inputs = tensordict.select(*[k for k in (keys.INSTRUCTION, keys.SEED) if k in tensordict.keys()])
        inputs.set(keys.STATE, torch.cat([state, poses.to(state.dtype)], dim=-1))  # [*B, S + P]
        tensordict.set(keys.ACTION_CHUNK, self.controller(inputs).get(keys.ACTION_CHUNK))  # [*B, H, A]
        return tensordict
