"""The one observation schema every simulator adapter serves, as explicit TorchRL specs.

Both :class:`~geoalign_rl.envs.maniskill.ManiSkillWrapper` and
:class:`~geoalign_rl.envs.mujoco.MujocoEnv` build their specs here, so a policy sees the same keys
(from :mod:`geoalign_rl.keys`) whatever the simulator::

    observation/image/<cam>            uint8   [3, H, W]
    observation/depth/<cam>            float32 [H, W] metres          (depth=True)
    observation/camera/<cam>/intrinsic float32 [3, 3]  OpenCV K       (camera_params=True)
    observation/camera/<cam>/extrinsic float32 [4, 4]  world -> OpenCV camera
    observation/state                  float32 [state_dim]
    language_instruction               NonTensorData str
    success                            bool    [1]
    seed                               int64   [1]   the seed the episode was reset with
    reward                             float32 [1]
    done, terminated, truncated        bool    [1]

Example:
    >>> spec = observation_spec(("cam",), (8, 8), 3, depth=True, camera_params=False, instruction="x")
    >>> spec[keys.image_key("cam")].shape, spec[keys.image_key("cam")].dtype
    (torch.Size([3, 8, 8]), torch.uint8)
    >>> sorted(done_spec().keys())
    ['done', 'terminated', 'truncated']
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded

from geoalign_rl import keys
from geoalign_rl.config import ConfigError

__all__ = ["observation_spec", "done_spec", "reward_spec", "check_env_compatible", "as_image_size", "hwc_to_chw", "reset_seed", "action_spec"]


def as_image_size(size: int | Sequence[int]) -> tuple[int, int]:
    """``(H, W)`` from an int (square) or a pair; a clear error otherwise.

    >>> as_image_size(64), as_image_size((48, 64))
    ((64, 64), (48, 64))
    """
    if isinstance(size, int) and not isinstance(size, bool):
        size = (size, size)
    size = tuple(int(s) for s in size)
    if len(size) != 2 or min(size) <= 0:
        raise ConfigError(f"image_size={size!r} is invalid: expected a positive int or (H, W)")
    return size  # type: ignore[return-value]


def hwc_to_chw(image: np.ndarray) -> torch.Tensor:
    """``[H, W, 3]`` -> contiguous ``[3, H, W]``, copied by numpy.

    ``torch``'s ``permute(...).contiguous()`` of a channels-last uint8 image runs its
    multi-threaded copy path, which took ~15 ms for a 128 x 128 image on a loaded 2-core machine
    against ~15 us for numpy's.

    >>> hwc_to_chw(np.zeros((4, 5, 3), dtype=np.uint8)).shape
    torch.Size([3, 4, 5])
    """
    return torch.from_numpy(np.ascontiguousarray(np.asarray(image).transpose(2, 0, 1)))


def observation_spec(
    cameras: Sequence[str],
    image_size: tuple[int, int],
    state_dim: int,
    *,
    depth: bool,
    camera_params: bool,
    instruction: str,
) -> Composite:
    """The observation spec: images (+ depth, + calibration), state, instruction, success, seed."""
    h, w = image_size
    obs = Composite(
        image=Composite(
            {cam: Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8) for cam in cameras}
        ),
        state=Unbounded(shape=(state_dim,), dtype=torch.float32),
    )
    if depth:
        obs["depth"] = Composite(
            {cam: Unbounded(shape=(h, w), dtype=torch.float32) for cam in cameras}
        )
    if camera_params:
        obs["camera"] = Composite(
            {
                cam: Composite(
                    intrinsic=Unbounded(shape=(3, 3), dtype=torch.float32),
                    extrinsic=Unbounded(shape=(4, 4), dtype=torch.float32),
                )
                for cam in cameras
            }
        )
    spec = Composite({keys.OBSERVATION: obs})
    spec[keys.INSTRUCTION] = NonTensor(shape=(), example_data=instruction)
    spec[keys.SUCCESS] = Categorical(2, shape=(1,), dtype=torch.bool)
    spec[keys.SEED] = Unbounded(shape=(1,), dtype=torch.int64)
    return spec


def done_spec() -> Composite:
    """``done``, ``terminated`` and ``truncated``, bool ``[1]`` (TorchRL's default lacks ``truncated``)."""
    return Composite(
        {k: Categorical(2, shape=(1,), dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
    )


def reward_spec() -> Unbounded:
    """``reward``, float32 ``[1]``."""
    return Unbounded(shape=(1,), dtype=torch.float32)


def check_env_compatible(
    env,
    *,
    cameras: Sequence[str] | None = None,
    image_size: int | Sequence[int] | None = None,
    state_dim: int | None = None,
    action_dim: int | None = None,
    who: str = "policy",
) -> None:
    """Raises :class:`ConfigError` naming both sides when ``env`` does not serve what ``who`` expects.

    ``env`` is any object with the env attributes (``camera_names``, ``image_size``,
    ``state_layout``, ``action_dim``); arguments left ``None`` are not checked.

    >>> class E: camera_names, image_size, state_layout, action_dim = ("a",), (8, 8), ("x",), 2
    >>> check_env_compatible(E(), cameras=("a",), state_dim=1)
    >>> check_env_compatible(E(), cameras=("b",))
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: policy expects cameras ('b',) but the env serves ('a',)
    """
    problems = []
    if cameras is not None and tuple(cameras) != tuple(env.camera_names):
        problems.append(f"cameras {tuple(cameras)!r} but the env serves {tuple(env.camera_names)!r}")
    if image_size is not None and as_image_size(image_size) != tuple(env.image_size):
        problems.append(f"image_size {as_image_size(image_size)} but the env serves {tuple(env.image_size)}")
    if state_dim is not None and state_dim != len(env.state_layout):
        problems.append(f"state_dim {state_dim} but the env serves {len(env.state_layout)} ({env.state_layout})")
    if action_dim is not None and action_dim != env.action_dim:
        problems.append(f"action_dim {action_dim} but the env serves {env.action_dim}")
    if problems:
        raise ConfigError(f"{who} expects " + "; ".join(problems))


def reset_seed(tensordict: TensorDictBase | None, next_seed: int | None) -> tuple[int | None, int | None]:
    """The seed of the episode a reset starts, and the ``next_seed`` after it.

    A non-negative ``keys.SEED`` in the reset tensordict wins (the evaluation schedule sets it);
    otherwise the seed given to ``env.set_seed`` counts up by one per reset; otherwise ``None``.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> reset_seed(TensorDict({keys.SEED: torch.tensor([7])}, []), 3)
    (7, 3)
    >>> reset_seed(None, 3), reset_seed(TensorDict({keys.SEED: torch.tensor([-1])}, []), None)
    ((3, 4), (None, None))
    """
    seed = None
    if tensordict is not None and keys.SEED in tensordict.keys():
        seed = int(tensordict.get(keys.SEED).reshape(-1)[0])
        seed = None if seed < 0 else seed
    if seed is None and next_seed is not None:
        seed, next_seed = next_seed, next_seed + 1
    return seed, next_seed


def action_spec(low, high) -> Bounded:
    """A float32 box action spec ``[action_dim]`` from per-dimension bounds."""
    low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
    return Bounded(low=low, high=high, shape=(low.shape[0],), dtype=torch.float32)
