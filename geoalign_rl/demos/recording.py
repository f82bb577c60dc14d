"""Recording one demonstration from a TorchRL env: replayed actions or an expert policy.

:func:`record_episode` resets the env with a seed (``keys.SEED`` in the reset tensordict), steps it
with a fixed action sequence or a policy, and returns the frame table the store keeps: frame ``t``
is the observation before action ``t`` (every camera, depth, calibration, state), the action,
``seed``, and the step's ``next`` outcome (``reward``, ``success``, ``done``, ``terminated``,
``truncated``). The next observation is not kept (it is frame ``t+1``).

**Noise injection** (DART, Laskey et al. 2017): with ``action_noise > 0`` an expert's action is
perturbed before the env executes it (temporally correlated Gaussian noise on ``noise_dims``, e.g.
the arm joints), while the frame keeps the expert's own action for the perturbed observation: the
demonstrations then show how the expert corrects a drift, which a policy needs once its own errors
move it off the expert's path. A replayed plan of absolute joint targets (the ALOHA experts) is
such a correction too: its target pulls the perturbed arm back onto the plan. The noise is drawn
from a generator seeded by the episode's seed.

``done`` marks the end of the demonstration: it is set on the last frame only, with
``terminated`` if the task was solved there and ``truncated`` otherwise. A simulator that ends
the episode early on success (ManiSkill does) does not cut the demonstration short; the per-step
``success`` signal is kept as recorded.

Example:
    >>> import torch
    >>> frames, success = record_episode(_CountingEnv(), seed=3, actions=torch.ones(4, 1))
    >>> frames.batch_size, success, frames["next", "done"].flatten().tolist()
    (torch.Size([4]), True, [False, False, False, True])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Unbounded

from geoalign_rl import keys

__all__ = ["record_episode"]

# what a frame keeps from the step tensordict and from its "next"
_FRAME_KEYS = (keys.OBSERVATION, keys.ACTION, keys.SEED)
_NEXT_KEYS = (keys.REWARD, keys.SUCCESS)


def record_episode(
    env,
    seed: int,
    *,
    actions: torch.Tensor | None = None,
    policy: Callable[[TensorDictBase], torch.Tensor] | None = None,
    max_steps: int | None = None,
    stop_on_success: bool = False,
    action_noise: float = 0.0,
    noise_correlation: float = 0.0,
    noise_dims: Sequence[int] | None = None,
) -> tuple[TensorDict, bool]:
    """Runs one episode and returns ``(frames [T], success at the last step)``.

    Args:
        env: an unbatched TorchRL env of this project (``geoalign_rl.tasks.make_env``).
        seed: reset seed.
        actions: ``[T, action_dim]`` actions to replay open loop (exclusive with ``policy``).
        policy: ``td -> action`` called on each observation tensordict.
        max_steps: step limit for ``policy`` (default: the env's ``max_episode_steps``).
        stop_on_success: with ``policy``, stop at the first step whose ``success`` is set.
        action_noise: the stationary std of the noise added to the executed action (the frame keeps
            the expert's or replayed action); 0: none.
        noise_correlation: the noise's step-to-step correlation ``rho`` in [0, 1):
            ``n_t = rho n_{t-1} + sqrt(1 - rho^2) action_noise eps_t`` (0: independent per step).
        noise_dims: the action dims perturbed (default: all).
    """
    if (actions is None) == (policy is None):
        raise ValueError("pass exactly one of actions= (replay) or policy= (expert)")
    if actions is not None:
        actions = torch.as_tensor(actions, dtype=torch.float32)
        if actions.dim() != 2 or actions.shape[0] == 0:
            raise ValueError(f"actions must be [T >= 1, action_dim]: got shape {list(actions.shape)}")
        steps = actions.shape[0]
    else:
        steps = max_steps or getattr(env, "max_episode_steps", None)
        if not steps:
            raise ValueError("policy recording needs max_steps (the env has no max_episode_steps)")
    if not (isinstance(action_noise, (int, float)) and math.isfinite(action_noise) and action_noise >= 0):
        raise ValueError(f"action_noise={action_noise!r} is invalid: expected a finite std >= 0")
    if not 0 <= noise_correlation < 1:
        raise ValueError(f"noise_correlation={noise_correlation!r} is invalid: expected a number in [0, 1)")
    shape = env.action_spec.shape
    dims = torch.arange(shape[-1]) if noise_dims is None else torch.as_tensor(list(noise_dims), dtype=torch.long)
    if dims.numel() and (dims.min() < 0 or dims.max() >= shape[-1]):
        raise ValueError(f"noise_dims={list(noise_dims)} is invalid: expected indices of the {shape[-1]} action dims")
    generator = torch.Generator().manual_seed(int(seed))
    noise = torch.zeros(dims.numel())
    td = env.reset(TensorDict({keys.SEED: torch.tensor([int(seed)])}, batch_size=[]))
    frames = []
    for t in range(int(steps)):
        action = actions[t] if actions is not None else torch.as_tensor(policy(td), dtype=torch.float32)
        action = action.reshape(shape)
        executed = action
        if action_noise:  # the env executes the perturbed action; the frame keeps the expert's
            eps = torch.randn(dims.numel(), generator=generator)
            noise = noise_correlation * noise + math.sqrt(1 - noise_correlation**2) * action_noise * eps
            executed = action.clone()
            executed[..., dims] += noise
        td.set(keys.ACTION, executed)
        td = env.step(td)
        frame = td.select(*_FRAME_KEYS, strict=False)
        frame.set(keys.ACTION, action)
        frame.set("next", td.get("next").select(*_NEXT_KEYS, strict=False))
        frames.append(frame)
        td = td.get("next").exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
        if policy is not None and stop_on_success and bool(frame.get(("next", keys.SUCCESS), torch.zeros(1)).any()):
            break
    out = torch.stack(frames).contiguous()
    success = bool(out.get(("next", keys.SUCCESS), torch.zeros(1, 1, dtype=torch.bool))[-1].any())
    n = out.batch_size[0]
    last = torch.arange(n).eq(n - 1).unsqueeze(-1)
    out.set(("next", keys.DONE), last)
    out.set(("next", keys.TERMINATED), last & success)
    out.set(("next", keys.TRUNCATED), last & (not success))
    return out, success


class _CountingEnv:
    """A tiny stand-in env for the example: succeeds once four unit actions were summed."""

    action_spec = Unbounded(shape=(1,))
    max_episode_steps = 8

    def reset(self, td):
        self.total = 0.0
        return TensorDict({keys.STATE: torch.zeros(1), keys.SEED: td[keys.SEED]}, batch_size=[])

    def step(self, td):
        self.total += float(td[keys.ACTION].sum())
        nxt = TensorDict({keys.STATE: torch.tensor([self.total]), keys.SEED: td[keys.SEED],
                          keys.REWARD: torch.zeros(1), keys.SUCCESS: torch.tensor([self.total >= 4]),
                          keys.DONE: torch.zeros(1, dtype=torch.bool)}, batch_size=[])
        td.set("next", nxt)
        return td
