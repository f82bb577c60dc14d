"""How a state dict differs from a model's: the one comparison behind every strict weight load.

Example:
    >>> from torch import nn
    >>> model = nn.Linear(2, 3)
    >>> state_dict_differences(model, {"weight": torch.zeros(3, 4), "extra": torch.zeros(1)})
    (['bias'], ['extra'], [('weight', (3, 4), (3, 2))])
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["state_dict_differences"]


def state_dict_differences(
    model: nn.Module, state: dict[str, torch.Tensor]
) -> tuple[list[str], list[str], list[tuple[str, tuple[int, ...], tuple[int, ...]]]]:
    """``(missing, unexpected, misshaped)`` keys of ``state`` against ``model.state_dict()``, sorted;
    a mis-shaped entry is ``(key, shape in state, shape in model)``."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    missing = sorted(set(expected) - set(got))
    unexpected = sorted(set(got) - set(expected))
    misshaped = sorted((k, got[k], expected[k]) for k in set(got) & set(expected) if got[k] != expected[k])
    return missing, unexpected, misshaped
