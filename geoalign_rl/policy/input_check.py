"""``check_observation``: refuses the observations the actor would silently turn into garbage.

The actor's stages accept many tensors they cannot use: a NaN state gives an all-NaN chunk, a float
image in ``[0, 1]`` is read as 0-255 pixels (near black), an image of the wrong size is resized
without complaint. :class:`~geoalign_rl.policy.actor.GeoAlignActor` calls this on every input
before its first stage; it reads only shapes and dtypes, plus one ``isfinite`` pass over the state.

Expected, for a :class:`~geoalign_rl.policy.config.GeoAlignConfig` ``config``:

* ``image_key(cam)`` for each of ``config.camera_names``: ``uint8 [*B, 3, H, W]`` with
  ``(H, W) = config.image_size``;
* ``STATE``: floating point ``[*B, config.state_dim]``, every value finite.

A missing key is left to the stage that reads it (its own ``KeyError``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import tiny_config
    >>> cfg = tiny_config()  # cameras cam_a, cam_b at 28x28, state_dim=5
    >>> td = TensorDict({keys.image_key("cam_a"): torch.zeros(2, 3, 28, 28), keys.STATE: torch.zeros(2, 5)}, [2])
    >>> check_observation(td, cfg)
    Traceback (most recent call last):
    ...
    ValueError: ('observation', 'image', 'cam_a') is float32 [2, 3, 28, 28]: expected uint8 [*B, 3, 28, 28] (pixels 0-255; a float image in [0, 1] converts with (x * 255).round().to(torch.uint8))
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from geoalign_rl import keys
from geoalign_rl.policy.config import GeoAlignConfig

__all__ = ["check_observation"]


def _describe(x: torch.Tensor) -> str:
    """``float32 [2, 3, 28, 28]``."""
    return f"{str(x.dtype).removeprefix('torch.')} {list(x.shape)}"


def check_observation(td: TensorDictBase, config: GeoAlignConfig) -> None:
    """Raises ``ValueError`` naming the key, what came and what was expected (see the module docstring)."""
    height, width = config.image_size
    for cam in config.camera_names:
        key = keys.image_key(cam)
        image = td.get(key, None)
        if image is None or not isinstance(image, torch.Tensor):
            continue
        if image.dtype != torch.uint8 or image.dim() < 3 or tuple(image.shape[-3:]) != (3, height, width):
            hint = ""
            if image.dtype.is_floating_point:
                hint = " (pixels 0-255; a float image in [0, 1] converts with (x * 255).round().to(torch.uint8))"
            raise ValueError(f"{key} is {_describe(image)}: expected uint8 [*B, 3, {height}, {width}]{hint}")
    state = td.get(keys.STATE, None)
    if state is None or not isinstance(state, torch.Tensor):
        return
    if not state.dtype.is_floating_point or state.dim() < 1 or state.shape[-1] != config.state_dim:
        raise ValueError(f"{keys.STATE} is {_describe(state)}: expected a floating-point [*B, {config.state_dim}]")
    finite = torch.isfinite(state)
    if not bool(finite.all()):
        bad = int((~finite).sum())
        raise ValueError(f"{keys.STATE} has {bad} non-finite value(s) (NaN or inf) of {state.numel()}: "
                         f"expected finite values")
