"""A tiny multi-camera TorchRL environment speaking this project's keys (tests only)."""

from __future__ import annotations

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from geoalign_rl import keys


class MultiCamToyEnv(EnvBase):
    """Random uint8 images per camera, a state that tracks the last action, fixed-length episodes.

    Sub-environment ``i`` ends after ``episode_length + i`` steps, so batched runs see partial resets.
    """

    def __init__(self, camera_names=("cam_a", "cam_b"), image_size=(28, 28), state_dim=5, action_dim=3,
                 episode_length=3, instruction="pick the cube", batch_size=()):
        super().__init__(batch_size=torch.Size(batch_size))
        self.camera_names = tuple(camera_names)
        self.image_size = tuple(image_size)
        self.state_layout = tuple(f"joint_{i}" for i in range(state_dim))
        self.action_dim = action_dim
        self.instruction = instruction
        b = self.batch_size
        n = max(1, b.numel())
        self._lengths = (episode_length + torch.arange(n)).reshape(b) if b else torch.tensor(episode_length)
        self._t = torch.zeros(b, dtype=torch.long)
        self._state = torch.zeros(*b, state_dim)
        obs = Composite(
            {keys.image_key(c): Unbounded(shape=(*b, 3, *self.image_size), dtype=torch.uint8) for c in self.camera_names},
            shape=b,
        )
        obs[keys.STATE] = Unbounded(shape=(*b, state_dim))
        obs[keys.INSTRUCTION] = NonTensor(shape=b, example_data=instruction)
        self.observation_spec = obs
        self.action_spec = Bounded(-1.0, 1.0, shape=(*b, action_dim))
        self.reward_spec = Unbounded(shape=(*b, 1))
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(*b, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(*b, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(*b, 1), dtype=torch.bool),
            shape=b,
        )

    def _obs(self) -> TensorDict:
        b = self.batch_size
        out = TensorDict({keys.image_key(c): torch.randint(0, 256, (*b, 3, *self.image_size), dtype=torch.uint8)
                          for c in self.camera_names}, batch_size=b)
        out[keys.STATE] = self._state.clone()
        out[keys.INSTRUCTION] = NonTensorStack(*[self.instruction] * b.numel()).reshape(b) if b else self.instruction
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self._t.zero_()
            self._state.zero_()
        else:
            mask = reset.reshape(self.batch_size)
            self._t[mask] = 0
            self._state[mask] = 0
        out = self._obs()
        out.update(self.full_done_spec.zero())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        action = tensordict.get(keys.ACTION)
        self._state[..., : self.action_dim] = action
        self._t = self._t + 1
        out = self._obs()
        done = (self._t >= self._lengths).unsqueeze(-1)
        out["reward"] = -action.norm(dim=-1, keepdim=True)
        out["done"] = done
        out["terminated"] = torch.zeros_like(done)
        out["truncated"] = done.clone()
        return out

    def _set_seed(self, seed):
        if seed is not None:
            torch.manual_seed(seed)
