"""``SymmetricYaw``: the yaw of a body that looks the same after a turn of 2 pi / n, made consistent.

A camera cannot tell a cube's yaw from the same cube turned by 90 degrees. An object-pose readout trained
on the oracle observation (``x y z``, the quaternion, ``cos/sin(k yaw)`` for k = 1, 2, 4) therefore
learns the quaternion and the k = 1, 2 harmonics only as an average over the four yaws an image allows,
which is no pose at all, while the k = 4 harmonic, the same for all four, it can learn. A controller
trained on the true oracle state expects entries that agree with each other. ``SymmetricYaw`` rewrites
every yaw entry of such a body from its n-fold harmonic: ``yaw = atan2(sin n yaw, cos n yaw) / n`` (one
of the n yaws the image allows, in ``(-pi / n, pi / n]``), then the quaternion of an upright body at that
yaw and ``cos/sin(k yaw)`` for each harmonic in the layout. The expert a controller imitates picks its grasp
from the yaw modulo the same symmetry (``tasks.aloha.experts.face_yaw``), so the state it is given stays one
its demonstrations cover. The positions and every other entry pass unchanged.

The bodies and their orders come from the task (``AlohaTask.yaw_symmetry``, served by the oracle env as
``oracle_yaw_symmetry``, keyed by each body's layout prefix).

Example:
    >>> import math, torch
    >>> layout = ("oracle/block/joint/x", "oracle/block/joint/qw", "oracle/block/joint/qz",
    ...           "oracle/block/joint/cos1yaw", "oracle/block/joint/sin1yaw",
    ...           "oracle/block/joint/cos4yaw", "oracle/block/joint/sin4yaw")
    >>> canonical = SymmetricYaw(layout, {"oracle/block/joint": 4})
    >>> yaw = 0.2 + math.pi / 2                       # a quarter turn from 0.2: the same picture
    >>> pose = torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0, math.cos(4 * yaw), math.sin(4 * yaw)])  # [P]
    >>> [round(v, 4) for v in canonical(pose).tolist()]   # x kept; the yaw entries of yaw 0.2
    [0.1, 0.995, 0.0998, 0.9801, 0.1987, 0.6967, 0.7174]
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import torch
from torch import nn

__all__ = ["SymmetricYaw"]

_HARMONIC = re.compile(r"^(cos|sin)(\d+)yaw$")


class SymmetricYaw(nn.Module):
    """``poses [*B, P] -> poses [*B, P]``, each symmetric body's yaw entries rewritten from its n-fold harmonic.

    Args:
        layout: the name of each pose entry (the oracle env's ``state_layout`` after the joint state).
        orders: ``{prefix: n}``: the entries named ``prefix/...`` belong to a body seen modulo 2 pi / n.
    """

    def __init__(self, layout: Sequence[str], orders: Mapping[str, int]):
        super().__init__()
        self.layout, self.orders = tuple(layout), {str(p): int(n) for p, n in orders.items()}
        self._bodies: list[tuple[int, int, int, dict[str, int], list[tuple[int, int, int]]]] = []
        for prefix, n in self.orders.items():
            if n < 2:
                raise ValueError(f"yaw symmetry {prefix}: {n} is invalid: expected an order n >= 2 (a cube: 4)")
            entries = {name[len(prefix) + 1:]: i for i, name in enumerate(self.layout) if name.startswith(prefix + "/")}
            if f"cos{n}yaw" not in entries or f"sin{n}yaw" not in entries:
                raise ValueError(f"the pose layout has no cos{n}yaw and sin{n}yaw entries of {prefix} ({sorted(entries)}): "
                                 f"expected the {n}-fold harmonic the yaw is read from")
            quat = {c: entries[c] for c in ("qw", "qx", "qy", "qz") if c in entries}
            harmonics = [(int(m[2]), entries[c], m[1] == "sin") for c in entries if (m := _HARMONIC.match(c))]
            self._bodies.append((n, entries[f"cos{n}yaw"], entries[f"sin{n}yaw"], quat, harmonics))

    def unobservable(self) -> list[int]:
        """The pose entries an image cannot tell and :meth:`forward` rewrites from the n-fold harmonic alone:
        each symmetric body's quaternion and its ``cos/sin(k yaw)`` with ``k`` not a multiple of ``n`` (what a
        readout composed with this rewrite need not learn, ``TrainConfig.pose_mask_symmetric_yaw``).

        >>> SymmetricYaw(("oracle/block/joint/x", "oracle/block/joint/qw", "oracle/block/joint/cos1yaw",
        ...               "oracle/block/joint/cos4yaw", "oracle/block/joint/sin4yaw"), {"oracle/block/joint": 4}).unobservable()
        [1, 2]
        """
        out = []
        for n, _, _, quat, harmonics in self._bodies:
            out += [*quat.values(), *(i for k, i, _ in harmonics if k % n)]
        return sorted(out)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        out = poses.clone()  # [*B, P]
        for n, cos_n, sin_n, quat, harmonics in self._bodies:
            yaw = torch.atan2(poses[..., sin_n], poses[..., cos_n]) / n  # [*B] in (-pi / n, pi / n]
            upright = {"qw": torch.cos(yaw / 2), "qx": torch.zeros_like(yaw), "qy": torch.zeros_like(yaw),
                       "qz": torch.sin(yaw / 2)}  # [*B] each: the quaternion of a turn by yaw about z
            for c, i in quat.items():
                out[..., i] = upright[c]
            for k, i, is_sin in harmonics:
                out[..., i] = torch.sin(k * yaw) if is_sin else torch.cos(k * yaw)  # [*B]
        return out

    def extra_repr(self) -> str:
        return f"orders={self.orders}"
