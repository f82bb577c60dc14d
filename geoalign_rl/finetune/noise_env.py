"""The noise-space environment of DSRL: the action is the flow's initial noise, one step is one chunk.

:func:`make_noise_env` wraps a task env (unbatched, this package's schema) in one
``Compose`` of TorchRL transforms, innermost first::

    TaskReward            reward <- dense | success | dense + bonus * success, minus step_penalty (every env step)
    RewardSum             episode_reward += reward                              (every env step)
    ChunkAction           executes ACTION_CHUNK [k, A] as k env steps; stops at done (TorchRL's MultiAction)
    ChunkReturn           reward <- episode_reward after the chunk - before it  (once per chunk)
    LatentObservation     frozen conditioning stages -> features + LATENT_OBSERVATION [*B, D]
    NoiseToChunk (inv)    LATENT_ACTION [*B, H*A] -> FLOW_NOISE -> flow head -> first k steps of the chunk

So the outer env's action spec is ``LATENT_ACTION`` (a box ``[-b, b]^{H*A}``), its reward is the
undiscounted sum of the executed steps' rewards, and its observation carries ``LATENT_OBSERVATION``
(the noise policy's input) besides the task's own keys. When the episode ends inside a chunk,
``MultiAction`` skips the remaining actions and the outer step is done; the chunk's reward is the
sum of the steps that ran (``RewardSum`` resets with the episode, so nothing leaks across
episodes), and its next observation is the episode's last one (:class:`ChunkAction` makes TorchRL's
skipped outer step run the transforms after it). The frozen features computed for an observation are reused by ``NoiseToChunk`` at the
next step, so the encoders run once per chunk.

Example:
    >>> import torch
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.tasks import make_env
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> from geoalign_rl.finetune.latent_policy import FrozenBase
    >>> env = make_env("aloha/transfer_cube", image_size=28, cameras=("cam_high",), max_episode_steps=5)
    >>> cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, horizon=4, replan_every=2,
    ...                   gep={"num_views": 1}, processor={"relative_action_dims": ()})
    >>> base = FrozenBase(make_policy(cfg, variant="rgb_only"))
    >>> noise_env = make_noise_env(env, base, reward="dense")
    >>> noise_env.action_keys, noise_env.full_action_spec[keys.LATENT_ACTION].shape
    (['latent_action'], torch.Size([56]))
    >>> td = noise_env.rollout(3)   # 3 chunks of 2 steps: the episode ends inside the third
    >>> td.shape, td[keys.LATENT_OBSERVATION].shape, bool(td[keys.NEXT, keys.DONE][-1])
    (torch.Size([3]), torch.Size([3, 30]), True)
    >>> noise_env.close()
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, MultiAction, RewardSum, TransformedEnv
from torchrl.envs.transforms import Transform

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.finetune.config import REWARDS
from geoalign_rl.finetune.latent_policy import FrozenBase

__all__ = ["make_noise_env", "TaskReward", "ChunkAction", "ChunkReturn", "LatentObservation", "NoiseToChunk"]


class TaskReward(Transform):
    """Per-step reward of the run: the env's dense reward, its success as 0/1, or dense + bonus * success;
    ``step_penalty`` is then subtracted from every step (a time cost: see ``FinetuneConfig.step_penalty``)."""

    def __init__(self, mode: str = "dense", success_bonus: float = 1.0, step_penalty: float = 0.0):
        if mode not in REWARDS:
            raise ConfigError(f"reward={mode!r} is invalid: expected one of {REWARDS}")
        if not step_penalty >= 0:
            raise ConfigError(f"step_penalty={step_penalty!r} is invalid: expected a number >= 0")
        super().__init__(in_keys=[keys.REWARD, keys.SUCCESS], out_keys=[keys.REWARD])
        self.mode, self.success_bonus, self.step_penalty = mode, float(success_bonus), float(step_penalty)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(keys.REWARD)  # [*B, 1]
        if self.mode != "dense":
            success = next_tensordict.get(keys.SUCCESS).to(reward.dtype)  # [*B, 1]
            reward = success if self.mode == "sparse" else reward + self.success_bonus * success
        if self.step_penalty:
            reward = reward - self.step_penalty
        next_tensordict.set(keys.REWARD, reward)
        return next_tensordict


class ChunkAction(MultiAction):
    """TorchRL's ``MultiAction`` that also finishes the outer step when the episode ends inside the chunk.

    When every env is done before the chunk's last action, ``MultiAction`` stops and the outer env
    *skips* its own step: TorchRL then fills ``next`` from the root tensordict (the last executed
    step's data) without running the transforms placed after ``MultiAction``. So the chunk's reward
    and the features of the last observation would be missing (a zero reward, the previous
    ``LATENT_OBSERVATION``). Here the later transforms of the same ``Compose`` run on the root in
    that case, so what TorchRL copies into ``next`` is right.
    """

    def __init__(self, *, finish: list[Transform], **kwargs):
        super().__init__(**kwargs)
        self.finish = list(finish)  # the transforms after this one (a plain list: not registered twice)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super()._inv_call(tensordict)
        step = out.get("_step", None)
        if step is not None and not step.any():  # every env finished inside the chunk: the outer step is skipped
            for transform in self.finish:
                out = transform._step(out, out)
        return out


class ChunkReturn(Transform):
    """Outer reward = the ``episode_reward`` gained over the chunk (place it after ``MultiAction``).

    The inverse pass (before the chunk runs) remembers ``episode_reward``; the forward pass (after it)
    writes the difference as the reward. A reset between chunks sets ``episode_reward`` to 0 before the
    inverse pass, so a chunk never counts the previous episode's rewards.
    """

    def __init__(self):
        super().__init__(in_keys=[keys.EPISODE_RETURN], out_keys=[keys.REWARD])
        self._before: torch.Tensor | None = None

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._before = tensordict.get(keys.EPISODE_RETURN).clone()
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._before is None:
            raise RuntimeError("ChunkReturn saw a step without its inverse pass: it must sit after MultiAction")
        next_tensordict.set(keys.REWARD, next_tensordict.get(keys.EPISODE_RETURN) - self._before)
        self._before = None
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


class LatentObservation(Transform):
    """Runs the frozen conditioning stages on every outer observation; adds ``LATENT_OBSERVATION``."""

    def __init__(self, base: FrozenBase, feature_specs: Composite):
        super().__init__(in_keys=[], out_keys=[keys.LATENT_OBSERVATION, *base.feature_keys])
        self.base = base
        self.feature_specs = feature_specs  # unbatched specs of the cached features (from a probe)

    def _add_features(self, td: TensorDictBase) -> TensorDictBase:
        self.base.features(td)
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._add_features(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._add_features(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        for key, spec in self.feature_specs.items(True, True):
            observation_spec[key] = spec.expand(*batch, *spec.shape).to(observation_spec.device)
        return observation_spec


class NoiseToChunk(Transform):
    """Inverse: ``LATENT_ACTION [*B, H*A]`` -> the base policy's chunk, its first ``execute_steps`` steps."""

    def __init__(self, base: FrozenBase, bound: float, execute_steps: int):
        super().__init__(in_keys_inv=[keys.LATENT_ACTION], out_keys_inv=[keys.ACTION_CHUNK])
        self.base, self.bound, self.execute_steps = base, float(bound), int(execute_steps)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        latent = tensordict.get(keys.LATENT_ACTION)
        chunk = self.base.chunk(tensordict, latent)  # [*B, H, A]
        tensordict.set(keys.ACTION_CHUNK, chunk[..., : self.execute_steps, :])
        return tensordict

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        actions = input_spec["full_action_spec"]
        batch = actions.shape
        del actions[keys.ACTION_CHUNK]
        actions[keys.LATENT_ACTION] = Bounded(-self.bound, self.bound, shape=(*batch, self.base.latent_dim),
                                              dtype=torch.float32, device=actions.device)
        input_spec["full_action_spec"] = actions
        return input_spec


def _feature_specs(env: EnvBase, base: FrozenBase) -> Composite:
    """Unbatched specs of the cached features and ``LATENT_OBSERVATION``, from one probe pass."""
    probe = env.full_observation_spec.zero()
    probe = probe.reshape(-1)[:1] if probe.batch_dims else probe.unsqueeze(0)
    base.features(probe)
    spec = Composite()
    for key in [*base.feature_keys, keys.LATENT_OBSERVATION]:
        value = probe.get(key)[0]
        if value.dtype == torch.bool:
            spec[key] = Bounded(0, 1, shape=value.shape, dtype=torch.bool)
        else:
            spec[key] = Unbounded(shape=value.shape, dtype=value.dtype)
    return spec


def make_noise_env(env: EnvBase, base: FrozenBase, *, reward: str = "dense", success_bonus: float = 1.0,
                   step_penalty: float = 0.0, noise_bound: float = 1.5,
                   execute_steps: int | None = None) -> TransformedEnv:
    """The DSRL env over ``env``: action ``LATENT_ACTION``, one chunk per step, summed rewards.

    Args:
        env: a task env of this package (single or batched) that serves what ``base`` expects.
        base: the frozen base policy.
        reward: ``dense`` (the env's reward: the task's normalized dense reward), ``sparse``
            (success 0/1 per step) or ``both`` (dense + ``success_bonus`` on success steps).
        step_penalty: subtracted from every executed step's reward.
        noise_bound: the box ``[-b, b]`` of the latent action.
        execute_steps: actions executed per chunk (default: the base policy's ``replan_every``).
    """
    if env.batch_size.numel() != 1 or env.batch_dims:
        raise ConfigError(f"make_noise_env needs an unbatched env (batch_size []), got batch_size {tuple(env.batch_size)}: "
                          "partial chunks at episode ends are only verified for single envs")
    base.config.check_env(env)
    k = base.config.replan_every if execute_steps is None else int(execute_steps)
    if not 1 <= k <= base.horizon:
        raise ConfigError(f"execute_steps={k} is invalid: expected an integer in [1, horizon={base.horizon}]")
    after_chunk = [ChunkReturn(), LatentObservation(base, _feature_specs(env, base))]
    transforms = Compose(
        TaskReward(reward, success_bonus, step_penalty),
        RewardSum(in_keys=[keys.REWARD], out_keys=[keys.EPISODE_RETURN]),
        ChunkAction(action_key=keys.ACTION, chunk_key=keys.ACTION_CHUNK, stack_rewards=False, finish=after_chunk),
        *after_chunk,
        NoiseToChunk(base, noise_bound, k),
    )
    noise_env = TransformedEnv(env, transforms, auto_unwrap=False)
    noise_env.execute_steps = k
    for name in ("task_id", "max_episode_steps"):
        if name in env.__dict__:
            setattr(noise_env, name, env.__dict__[name])
    return noise_env
