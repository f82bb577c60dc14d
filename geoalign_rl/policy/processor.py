"""Pre/post-processing of the policy: state and action normalization with dataset statistics, and
the action representation (relative joint deltas for arm joints, absolute gripper commands).

The paper (Table "Training and deployment configuration") predicts arm actions as deltas relative
to the current joint state and gripper actions as absolute commands; the ALOHA environment takes
absolute joint targets. :class:`PolicyProcessor` maps between the two:

* training: absolute targets ``A [*, H, A_dim]`` -> ``encode_actions`` -> deltas on the relative dims
  (``A[..., i] - s[..., j(i)]``), then normalized with the action statistics;
* inference: the head's normalized chunk -> ``decode_actions`` -> de-normalized, plus the current
  state on the relative dims -> absolute targets.

Statistics come from :meth:`PolicyProcessor.fit` (mean/std of the state and of the *encoded* actions
over a dataset); before fitting the processor is the identity on the normalization part. They are
buffers of the two modules the actor runs (:class:`StateNormalizer` as ``preprocess``,
:class:`ActionCodec` as ``postprocess``), so they travel with the policy checkpoint.

Example:
    >>> import torch
    >>> cfg = ProcessorConfig(relative_action_dims=(0,))
    >>> proc = PolicyProcessor(cfg, state_dim=2, action_dim=2)
    >>> state = torch.tensor([[1.0, 5.0]])
    >>> target = torch.tensor([[[1.5, 0.2], [2.0, 0.4]]])  # [B, H, A] absolute
    >>> proc.encode_actions(target, state)  # dim 0 becomes a delta, dim 1 stays absolute
    tensor([[[0.5000, 0.2000],
             [1.0000, 0.4000]]])
    >>> torch.allclose(proc.decode_actions(proc.encode_actions(target, state), state), target)
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from geoalign_rl.config import PresetConfig, check

__all__ = ["ProcessorConfig", "PolicyProcessor", "StateNormalizer", "ActionCodec", "ALOHA_RELATIVE_DIMS",
           "relative_dims_for_layouts"]

# ALOHA 14-D layout: left arm 6, left gripper 1, right arm 6, right gripper 1.
ALOHA_RELATIVE_DIMS = (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12)


def relative_dims_for_layouts(state_layout: Sequence[str], action_layout: Sequence[str]) -> dict[str, Any]:
    """The paper's action representation for an env, as :class:`ProcessorConfig` fields.

    An action dim named like a state entry (``env.action_layout`` names an absolute joint-position
    target after its joint) is predicted relative to that entry, except a gripper's (a name holding
    ``"gripper"``), which stays an absolute command. Delta actions (end-effector or joint deltas) are
    named otherwise and stay as they are.

    Example:
        >>> relative_dims_for_layouts(("j1", "j2", "left_gripper", "tcp_x"), ("j1", "j2", "left_gripper"))
        {'relative_action_dims': (0, 1), 'relative_state_index': None}
        >>> relative_dims_for_layouts(("a", "b"), ("b",))  # action 0 is relative to state 1
        {'relative_action_dims': (0,), 'relative_state_index': (1,)}
        >>> relative_dims_for_layouts(("j1", "j2"), ("arm/0", "arm/1", "gripper/0"))  # deltas
        {'relative_action_dims': (), 'relative_state_index': None}
    """
    position = {name: i for i, name in enumerate(state_layout)}
    dims = tuple(i for i, name in enumerate(action_layout) if name in position and "gripper" not in name)
    index = tuple(position[action_layout[i]] for i in dims)
    return {"relative_action_dims": dims, "relative_state_index": None if index == dims else index}


@dataclass
class ProcessorConfig(PresetConfig):
    """Action representation and normalization (paper Table "Training and deployment configuration":
    relative joint deltas for arm joints, absolute gripper commands)."""

    # Action dims predicted as deltas relative to the current state; the others are absolute.
    relative_action_dims: tuple[int, ...] = ()
    # State index each relative action dim is relative to (same length); None = the same index.
    relative_state_index: tuple[int, ...] | None = None
    # "mean_std" (z-score with dataset statistics) or "none".
    normalization: str = "mean_std"
    # Floor on the standard deviation (in the dimension's own unit: rad, m, quaternion). A dimension
    # that varies less than this across the data set (a resting object's height, a flat object's
    # tilt, an idle joint) is divided by the floor, not blown up to unit variance: at 1e-6 such sim
    # noise became O(1) per-episode features, an episode id to memorize (benchmarks/LADDER.md).
    eps: float = 1e-3

    PRESETS: ClassVar[dict] = {
        # ALOHA: 12 arm joints relative, 2 grippers absolute.
        "paper": {"relative_action_dims": ALOHA_RELATIVE_DIMS},
        "cpu": {"relative_action_dims": ALOHA_RELATIVE_DIMS},
    }

    def __post_init__(self):
        self.relative_action_dims = tuple(int(i) for i in self.relative_action_dims)
        check(len(set(self.relative_action_dims)) == len(self.relative_action_dims), "relative_action_dims",
              self.relative_action_dims, "distinct action indices")
        if self.relative_state_index is not None:
            self.relative_state_index = tuple(int(i) for i in self.relative_state_index)
            check(len(self.relative_state_index) == len(self.relative_action_dims), "relative_state_index",
                  self.relative_state_index, f"one state index per relative action dim ({len(self.relative_action_dims)})")
        check(self.normalization in ("mean_std", "none"), "normalization", self.normalization, "'mean_std' or 'none'")
        check(self.eps > 0, "eps", self.eps, "a positive number")


class StateNormalizer(nn.Module):
    """``(s - mean) / std`` with dataset statistics (buffers); the actor's ``preprocess`` stage."""

    def __init__(self, config: ProcessorConfig, state_dim: int):
        super().__init__()
        self.config = config
        self.state_dim = state_dim
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        if self.config.normalization == "none":
            return state
        return (state - self.state_mean) / self.state_std


class ActionCodec(nn.Module):
    """Absolute chunks <-> the head's normalized (relative where configured) chunks; the actor's
    ``postprocess`` stage decodes."""

    def __init__(self, config: ProcessorConfig, state_dim: int, action_dim: int):
        super().__init__()
        rel = config.relative_action_dims
        idx = config.relative_state_index if config.relative_state_index is not None else rel
        for i in rel:
            check(0 <= i < action_dim, "relative_action_dims", rel, f"indices in [0, action_dim={action_dim})",
                  owner="ProcessorConfig")
        for j in idx:
            check(0 <= j < state_dim, "relative_state_index", idx, f"indices in [0, state_dim={state_dim})",
                  owner="ProcessorConfig")
        self.config = config
        self.action_dim = action_dim
        self.register_buffer("relative_dims", torch.tensor(rel, dtype=torch.long))
        self.register_buffer("relative_state_index", torch.tensor(idx, dtype=torch.long))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def to_relative(self, actions: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Absolute ``[*, H, A]`` -> deltas w.r.t. ``state [*, S]`` on the relative dims."""
        if self.relative_dims.numel() == 0:
            return actions
        out = actions.clone()
        ref = state[..., self.relative_state_index].unsqueeze(-2)  # [*, 1, R]
        out[..., self.relative_dims] = actions[..., self.relative_dims] - ref  # [*, H, R]
        return out

    def encode(self, actions: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Absolute chunk ``[*, H, A]`` and raw state ``[*, S]`` -> the head's normalized target."""
        encoded = self.to_relative(actions, state)  # [*, H, A]
        if self.config.normalization == "mean_std":
            encoded = (encoded - self.action_mean) / self.action_std
        return encoded

    def forward(self, chunk: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The head's normalized chunk ``[*, H, A]`` and raw state ``[*, S]`` -> absolute targets."""
        out = chunk * self.action_std + self.action_mean if self.config.normalization == "mean_std" else chunk.clone()
        if self.relative_dims.numel():
            ref = state[..., self.relative_state_index].unsqueeze(-2)  # [*, 1, R]
            out[..., self.relative_dims] = out[..., self.relative_dims] + ref  # [*, H, R]
        return out


class PolicyProcessor:
    """The pair (:class:`StateNormalizer`, :class:`ActionCodec`) with one ``fit`` for both.

    Build it from a config (``PolicyProcessor(config, state_dim, action_dim)``) or, for an actor,
    get the view onto its own stages with ``actor.processor``.
    """

    def __init__(self, config: ProcessorConfig | None = None, state_dim: int | None = None, action_dim: int | None = None,
                 *, state: StateNormalizer | None = None, action: ActionCodec | None = None):
        if state is None or action is None:
            if config is None or state_dim is None or action_dim is None:
                raise ValueError("PolicyProcessor needs (config, state_dim, action_dim) or (state=, action=)")
            state, action = StateNormalizer(config, state_dim), ActionCodec(config, state_dim, action_dim)
        self.state = state
        self.action = action

    @property
    def fitted(self) -> bool:
        """True once :meth:`fit` has set the statistics."""
        return bool(self.state.fitted) and bool(self.action.fitted)

    @torch.no_grad()
    def fit(self, states: torch.Tensor, actions: torch.Tensor, action_is_pad: torch.Tensor | None = None) -> "PolicyProcessor":
        """Sets the statistics from ``states [N, S]`` and absolute chunks ``actions [N, H, A]``.

        Action statistics are those of the encoded (relative where configured) actions, over the
        non-padded chunk steps.
        """
        S, A = self.state.state_dim, self.action.action_dim
        if states.dim() != 2 or states.shape[-1] != S:
            raise ValueError(f"states of shape {tuple(states.shape)}: expected [N, {S}]")
        if actions.dim() != 3 or actions.shape[0] != states.shape[0] or actions.shape[-1] != A:
            raise ValueError(f"actions of shape {tuple(actions.shape)}: expected [{states.shape[0]}, H, {A}]")
        eps = self.state.config.eps
        flat = self.action.to_relative(actions, states).reshape(-1, A)  # [N*H, A]
        if action_is_pad is not None:
            flat = flat[~action_is_pad.reshape(-1)]
        self.state.state_mean.copy_(states.mean(0))
        self.state.state_std.copy_(states.std(0, unbiased=False).clamp_min(eps))
        self.action.action_mean.copy_(flat.mean(0))
        self.action.action_std.copy_(flat.std(0, unbiased=False).clamp_min(eps))
        self.state.fitted.fill_(True)
        self.action.fitted.fill_(True)
        return self

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        """``(s - mean) / std`` (identity with ``normalization="none"``)."""
        return self.state(state)

    def encode_actions(self, actions: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Absolute chunk ``[*, H, A]`` and raw state ``[*, S]`` -> the head's normalized target."""
        return self.action.encode(actions, state)

    def decode_actions(self, chunk: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The head's normalized chunk ``[*, H, A]`` and raw state ``[*, S]`` -> absolute targets."""
        return self.action(chunk, state)
