"""``PoseHold``: a composed policy's readout held at its first look while the objects cannot have moved.

On the rung-3 tasks the objects lie still until a gripper takes one: the plate never moves, the block
only once grasped. A readout's first look at them is its best (on plate_top's validation seeds the block
is 0.34 cm off at step 0 and 1.8 cm at steps 20-59, as the arm comes into view and covers it), so a
composition that keeps reading them during the reach hands its controller a worse estimate of a pose that
has not changed. ``PoseHold`` gives the controller, per episode,

* for each *static* body (never grasped: the plate), the readout's estimate at the episode's first step;
* for each *until-grasp* body (the block), that first estimate until a gripper that has opened (its
  normalized opening above ``open_above``) closes again (below ``close_below``), then the readout's
  estimate of each step;
* every other entry as the readout gives it.

The grippers are the joint state's, which the policy reads anyway (proprioception, not privileged), and the
episode's first step is the reset marker ``is_init`` the env writes (TorchRL's ``InitTracker``). It keeps one
row of state per env of a batch and starts a row over where ``is_init`` is set.

Example:
    >>> layout = ["oracle/plate/joint/x", "oracle/block/joint/x"]
    >>> hold = PoseHold(PoseHoldConfig(static=("plate",), until_grasp=("block",)), layout, grippers=[0])
    >>> first = hold(torch.tensor([[1.0, 2.0]]), torch.tensor([[0.1]]), torch.tensor([True]))
    >>> hold(torch.tensor([[5.0, 6.0]]), torch.tensor([[0.95]]), torch.tensor([False])).tolist()  # opened: held
    [[1.0, 2.0]]
    >>> hold(torch.tensor([[5.0, 6.0]]), torch.tensor([[0.6]]), torch.tensor([False])).tolist()   # closed: the block read
    [[1.0, 6.0]]
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch
from torch import nn

from geoalign_rl.config import ConfigError

__all__ = ["PoseHold", "PoseHoldConfig", "body_of"]


def body_of(entry: str) -> str:
    """The body a pose entry belongs to: ``oracle/<body>[/joint|_joint]/<coordinate>`` -> ``<body>``.

    >>> body_of("oracle/block/joint/cos4yaw"), body_of("oracle/ice_cube_joint/x")
    ('block', 'ice_cube')
    """
    stem = entry.rsplit("/", 1)[0]
    return stem.removeprefix("oracle/").removesuffix("/joint").removesuffix("_joint")


@dataclass(frozen=True)
class PoseHoldConfig:
    """Which bodies a composed policy holds at the readout's first look, and when a grasp releases them."""

    static: tuple[str, ...] = ()  # bodies held for the whole episode (never grasped: a plate, a box)
    until_grasp: tuple[str, ...] = ()  # bodies held until a gripper closes after opening (the grasped block)
    open_above: float = 0.9  # a gripper counts as opened once its normalized opening exceeds this (experts: 0.97)
    close_below: float = 0.7  # ... and as closed on an object once it falls below this again (on the block: 0.6)

    def __post_init__(self):
        object.__setattr__(self, "static", tuple(self.static))
        object.__setattr__(self, "until_grasp", tuple(self.until_grasp))
        both = set(self.static) & set(self.until_grasp)
        if both:
            raise ConfigError(f"PoseHoldConfig: {sorted(both)} are both static and until_grasp: expected each body once")
        if not 0.0 < self.close_below < self.open_above < 1.0:
            raise ConfigError(f"PoseHoldConfig: close_below={self.close_below}, open_above={self.open_above}: "
                              "expected 0 < close_below < open_above < 1 (normalized gripper openings)")

    @property
    def enabled(self) -> bool:
        return bool(self.static or self.until_grasp)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, spec: dict, source: str = "pose_hold") -> "PoseHoldConfig":
        fields = {"static", "until_grasp", "open_above", "close_below"}
        if not isinstance(spec, dict) or not set(spec) <= fields:
            raise ConfigError(f"{source}: {spec!r}: expected a dict of {sorted(fields)}")
        return cls(**spec)


class PoseHold(nn.Module):
    """``(poses [B, P], state [B, S], is_init [B]) -> poses [B, P]`` with the held bodies' entries replaced by
    their first look (see the module docstring). Keeps per-env state between calls (not in the state dict).

    Args:
        config: the bodies held and the gripper thresholds.
        layout: the ``P`` pose entry names (``oracle/<body>/...``, the oracle env's).
        grippers: indices of the gripper openings in the joint state (normalized, 0 closed, 1 open).
    """

    def __init__(self, config: PoseHoldConfig, layout: Sequence[str], grippers: Sequence[int]):
        super().__init__()
        bodies = [body_of(e) for e in layout]
        unknown = sorted(set(config.static + config.until_grasp) - set(bodies))
        if unknown:
            raise ConfigError(f"pose hold bodies {unknown} are not in the readout's poses: expected some of "
                              f"{sorted(set(bodies))}")
        if config.until_grasp and not grippers:
            raise ConfigError(f"pose hold until_grasp={list(config.until_grasp)} needs the grippers' entries of the "
                              "joint state: the reader's state layout names none (expected names ending in 'gripper')")
        self.config, self.grippers = config, [int(g) for g in grippers]
        self.register_buffer("_static", torch.tensor([b in config.static for b in bodies]), persistent=False)
        self.register_buffer("_until", torch.tensor([b in config.until_grasp for b in bodies]), persistent=False)
        self._first: torch.Tensor | None = None  # [B, P] the first look of each env's episode
        self._opened: torch.Tensor | None = None  # [B, G] whether each gripper opened this episode
        self._grasped: torch.Tensor | None = None  # [B] whether an opened gripper closed again

    @property
    def size(self) -> int:
        """``P``: the pose entries it holds or passes."""
        return int(self._static.numel())

    def reset(self) -> None:
        """Forgets every env's episode (the next call starts them all over)."""
        self._first = self._opened = self._grasped = None

    def forward(self, poses: torch.Tensor, state: torch.Tensor, is_init: torch.Tensor) -> torch.Tensor:
        B, _ = poses.shape
        start = is_init.reshape(B).to(torch.bool)
        if self._first is None or self._first.shape != poses.shape:
            start = torch.ones(B, dtype=torch.bool, device=poses.device)  # a new batch: every env starts over
            self._first = poses.detach().clone()
            self._opened = torch.zeros(B, len(self.grippers), dtype=torch.bool, device=poses.device)
            self._grasped = torch.zeros(B, dtype=torch.bool, device=poses.device)
        self._first = torch.where(start[:, None], poses.detach(), self._first)
        self._opened = self._opened & ~start[:, None]
        self._grasped = self._grasped & ~start
        if self.grippers:
            opening = state[:, self.grippers].to(poses.dtype)  # [B, G]
            self._grasped = self._grasped | (self._opened & (opening < self.config.close_below)).any(-1)
            self._opened = self._opened | (opening > self.config.open_above)
        held = self._static[None, :] | (self._until[None, :] & ~self._grasped[:, None])  # [B, P]
        return torch.where(held, self._first, poses)
