"""A cheap env with known rewards for the fine-tuning tests, and a tiny base policy for it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from geoalign_rl import keys
from geoalign_rl.envs.schema import action_spec, done_spec, observation_spec, reset_seed, reward_spec


class CountingEnv(EnvBase):
    """Schema-serving toy env: step t (1-based) of an episode gives reward ``t`` (known sums).

    Episodes last ``length`` steps (truncated), or end at step ``success_at`` (terminated, success).
    The state moves with the action, so the policy matters. Two 28x28 cameras, 5-D state, 3-D action
    (what ``tiny_config()`` expects).
    """

    camera_names = ("cam_a", "cam_b")
    image_size = (28, 28)
    state_layout = tuple(f"s{i}" for i in range(5))
    action_dim = 3
    instruction = "count"

    def __init__(self, length: int = 7, success_at: int | None = None):
        super().__init__(batch_size=torch.Size([]))
        self.length, self.success_at, self.max_episode_steps = length, success_at, length
        self.task_id = "toy/counting"
        self.action_spec = action_spec(-torch.ones(3) * 10, torch.ones(3) * 10)
        self.observation_spec = observation_spec(self.camera_names, self.image_size, 5, depth=False,
                                                 camera_params=False, instruction=self.instruction)
        self.reward_spec = reward_spec()
        self.done_spec = done_spec()
        self._t, self._seed, self._next_seed, self._state = 0, -1, None, torch.zeros(5)
        self.rewards: list[float] = []  # every reward served, in order
        self.states: list[torch.Tensor] = []  # the state after every step, in order

    def _obs(self, success: bool) -> TensorDict:
        g = torch.Generator().manual_seed(max(self._seed, 0) * 100 + self._t)
        images = {c: torch.randint(0, 255, (3, 28, 28), dtype=torch.uint8, generator=g) for c in self.camera_names}
        td = TensorDict({keys.OBSERVATION: {"image": images, "state": self._state.clone()},
                         keys.SUCCESS: torch.tensor([success]), keys.SEED: torch.tensor([self._seed])}, [])
        td.set_non_tensor(keys.INSTRUCTION, self.instruction)
        return td

    def _reset(self, tensordict=None, **kwargs):
        seed, self._next_seed = reset_seed(tensordict, self._next_seed)
        self._seed = -1 if seed is None else seed
        self._t, self._state = 0, torch.full((5,), float(max(self._seed, 0) % 3))
        out = self._obs(False)
        out.update({k: torch.zeros(1, dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)})
        return out

    def _step(self, tensordict):
        self._t += 1
        self._state[:3] += tensordict.get(keys.ACTION).detach().reshape(3).clamp(-1, 1) * 0.1
        success = self.success_at is not None and self._t >= self.success_at
        truncated = self._t >= self.length
        reward = float(self._t)
        self.rewards.append(reward)
        self.states.append(self._state.clone())
        out = self._obs(success)
        out.update({keys.REWARD: torch.tensor([reward]), keys.TERMINATED: torch.tensor([success]),
                    keys.TRUNCATED: torch.tensor([truncated]), keys.DONE: torch.tensor([success or truncated])})
        return out

    def _set_seed(self, seed):
        self._next_seed = seed


@pytest.fixture
def counting_env():
    return CountingEnv
