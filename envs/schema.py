"""The one observation schema every simulator adapter serves: its TorchRL specs and its TensorDicts.

:class:`~geoalign_rl.envs.maniskill.ManiSkillWrapper`, :class:`~geoalign_rl.envs.mujoco.MujocoEnv`
and :class:`~geoalign_rl.envs.libero.LiberoEnv` declare their specs with :func:`observation_spec`,
:func:`done_spec` and :func:`reward_spec`, and build what ``_reset`` / ``_step`` return with
:func:`observation_tensordict` then :func:`reset_output` / :func:`step_output`, so a policy sees
the same keys (from :mod:`geoalign_rl.keys`, never retyped) whatever the simulator::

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
    >>> obs = observation_tensordict({"cam": torch.zeros(3, 8, 8, dtype=torch.uint8)}, np.zeros(3), success=False,
    ...                              seed=7, instruction="x", depths={"cam": torch.zeros(8, 8)})
    >>> td = step_output(obs, reward=0.5, terminated=False, truncated=True)
    >>> spec.is_in(td.select(*spec.keys(True, True))), bool(td[keys.DONE]), td[keys.SEED].tolist()
    (True, True, [7])
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded

from geoalign_rl import keys
from geoalign_rl.config import ConfigError

__all__ = [
    "observation_spec",
    "done_spec",
    "reward_spec",
    "action_spec",
    "observation_tensordict",
    "reset_output",
    "step_output",
    "action_array",
    "check_env_compatible",
    "as_image_size",
    "hwc_to_chw",
    "reset_seed",
    "unnamed_action_layout",
]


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
    """The observation spec: images (+ depth, + calibration), state, instruction, success, seed.

    Without a camera there is no image, depth or calibration entry at all: an empty nested entry is
    dropped by TorchRL's step bookkeeping at some steps and not others, which breaks the stacking of
    collectors and ``ParallelEnv``.
    """
    h, w = image_size
    spec = Composite()
    if cameras:
        spec[keys.IMAGE] = Composite({cam: Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8) for cam in cameras})
    spec[keys.STATE] = Unbounded(shape=(state_dim,), dtype=torch.float32)
    if depth and cameras:
        spec[keys.DEPTH] = Composite({cam: Unbounded(shape=(h, w), dtype=torch.float32) for cam in cameras})
    if camera_params and cameras:
        spec[keys.CAMERA] = Composite()
        for cam in cameras:
            spec[keys.intrinsic_key(cam)] = Unbounded(shape=(3, 3), dtype=torch.float32)
            spec[keys.extrinsic_key(cam)] = Unbounded(shape=(4, 4), dtype=torch.float32)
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


def unnamed_action_layout(action_dim: int) -> tuple[str, ...]:
    """``env.action_layout`` of an env that names no action dim: ``action/<i>``, none named like a state entry
    (an action dim that is an absolute target of a state entry carries that entry's name).

    >>> unnamed_action_layout(2)
    ('action/0', 'action/1')
    """
    return tuple(f"action/{i}" for i in range(action_dim))


def reset_seed(
    tensordict: TensorDictBase | None, next_seed: int | None, seed: int | None = None
) -> tuple[int | None, int | None]:
    """The seed of the episode a reset starts, and the ``next_seed`` after it.

    ``seed`` (the ``env.reset(seed=...)`` keyword) wins; then a non-negative ``keys.SEED`` in the
    reset tensordict (the evaluation schedule sets it); otherwise the seed given to ``env.set_seed``
    counts up by one per reset; otherwise ``None``. Use the keyword through a ``TransformedEnv``:
    TorchRL's ``TransformedEnv.reset`` keeps only the reset and state keys of the tensordict it is
    given, so a ``keys.SEED`` entry never reaches the base env there, while keywords do.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> reset_seed(TensorDict({keys.SEED: torch.tensor([7])}, []), 3)
    (7, 3)
    >>> reset_seed(None, 3), reset_seed(TensorDict({keys.SEED: torch.tensor([-1])}, []), None)
    ((3, 4), (None, None))
    >>> reset_seed(TensorDict({keys.SEED: torch.tensor([7])}, []), 3, seed=5)
    (5, 3)
    """
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed={seed!r} is invalid: expected None or an integer >= 0")
        return int(seed), next_seed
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


def observation_tensordict(
    images: Mapping[str, torch.Tensor],
    state,
    *,
    success,
    seed: int,
    instruction: str,
    depths: Mapping[str, torch.Tensor] | None = None,
    calibration: Mapping[str, tuple[torch.Tensor, torch.Tensor]] | None = None,
    device=None,
) -> TensorDict:
    """One observation of the schema, every entry at its key from :mod:`geoalign_rl.keys`.

    Args:
        images: ``{camera: uint8 [3, H, W]}`` in serving order (``{}``: no image entry, as in the spec).
        state: the proprioceptive state (array or tensor), served as float32 ``[state_dim]``.
        success: the task's success now (bool, or a one-element tensor).
        seed: the episode's seed (``-1`` when it was reset without one).
        instruction: the language instruction (a ``NonTensorData`` entry).
        depths: ``{camera: float32 [H, W] metres}``; ``None`` (or ``{}``) serves no depth entry.
        calibration: ``{camera: (intrinsic [3, 3], extrinsic [4, 4])}``; ``None`` (or ``{}``) serves none.
        device: moves the tensors there (before the instruction is set) unless it is already theirs.
    """
    td = TensorDict(batch_size=())
    for cam, image in images.items():
        td[keys.image_key(cam)] = image
    td[keys.STATE] = torch.as_tensor(state, dtype=torch.float32)
    if depths:
        for cam, depth in depths.items():
            td[keys.depth_key(cam)] = depth
    if calibration:
        for cam, (intrinsic, extrinsic) in calibration.items():
            td[keys.intrinsic_key(cam)] = intrinsic
            td[keys.extrinsic_key(cam)] = extrinsic
    td[keys.SUCCESS] = torch.as_tensor(success, dtype=torch.bool).reshape(1).cpu()
    td[keys.SEED] = torch.tensor([seed], dtype=torch.int64)
    if device is not None and td.device != device:
        td = td.to(device)
    td.set_non_tensor(keys.INSTRUCTION, instruction)
    return td


def step_output(observation: TensorDictBase, *, reward, terminated: bool, truncated: bool) -> TensorDictBase:
    """``observation`` (in place) with the step's ``reward`` (float32 ``[1]``) and done flags (bool ``[1]``).

    ``reward=None`` adds no reward entry (a reset); ``done`` is ``terminated or truncated``.
    """
    terminated, truncated = bool(terminated), bool(truncated)
    entries = {} if reward is None else {keys.REWARD: torch.as_tensor(reward, dtype=torch.float32).reshape(1).cpu()}
    entries.update(
        {
            keys.DONE: torch.tensor([terminated or truncated]),
            keys.TERMINATED: torch.tensor([terminated]),
            keys.TRUNCATED: torch.tensor([truncated]),
        }
    )
    observation.update(entries)
    return observation


def reset_output(observation: TensorDictBase) -> TensorDictBase:
    """``observation`` (in place) with ``done``, ``terminated`` and ``truncated`` all False: a reset's output."""
    return step_output(observation, reward=None, terminated=False, truncated=False)


def action_array(tensordict: TensorDictBase) -> np.ndarray:
    """The step's ``action`` as a flat float64 numpy array (what MuJoCo and robosuite take)."""
    return tensordict.get(keys.ACTION).detach().cpu().to(torch.float64).numpy().reshape(-1)
