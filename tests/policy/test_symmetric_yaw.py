"""SymmetricYaw: the yaw entries of a body seen modulo a turn, rewritten from its n-fold harmonic."""

from __future__ import annotations

import math

import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

PREFIX = "oracle/block/joint"
COORDS = ("x", "y", "z", "qw", "qx", "qy", "qz", "cos1yaw", "sin1yaw", "cos2yaw", "sin2yaw", "cos4yaw", "sin4yaw")
LAYOUT = ("oracle/plate/joint/x", "oracle/plate/joint/y", "oracle/plate/joint/z") + tuple(f"{PREFIX}/{c}" for c in COORDS)


def _pose(yaw: torch.Tensor) -> torch.Tensor:
    """``[N, 16]``: the oracle entries of plate_top for an upright block at ``yaw`` (``[N]``)."""
    n = len(yaw)
    plate, xyz = torch.rand(n, 3), torch.rand(n, 3)
    quat = torch.stack([torch.cos(yaw / 2), torch.zeros(n), torch.zeros(n), torch.sin(yaw / 2)], -1)
    harmonics = torch.stack([f(k * yaw) for k in (1, 2, 4) for f in (torch.cos, torch.sin)], -1)
    return torch.cat([plate, xyz, quat, harmonics], -1)


def test_the_four_quarter_turns_of_a_cube_give_one_consistent_pose():
    torch.manual_seed(0)
    canonical = SymmetricYaw(LAYOUT, {PREFIX: 4})
    yaw = (torch.rand(64) * 2 - 1) * math.pi
    base = _pose(yaw)
    want = canonical(base)
    for k in (1, 2, 3):
        turned = _pose(yaw + k * math.pi / 2)
        turned[:, :6] = base[:, :6]  # the same positions
        torch.testing.assert_close(canonical(turned), want, atol=1e-5, rtol=0)
    torch.testing.assert_close(want[:, :6], base[:, :6])  # positions pass unchanged
    torch.testing.assert_close(want[:, -2:], base[:, -2:], atol=1e-6, rtol=0)  # the 4-fold harmonic is kept
    got = 2 * torch.atan2(want[:, 9], want[:, 6])  # the quaternion's yaw: within (-pi/4, pi/4]
    assert got.abs().max() <= math.pi / 4 + 1e-5
    torch.testing.assert_close(torch.cos(4 * got), base[:, -2], atol=1e-5, rtol=0)  # the same yaw modulo a turn
    again = _pose(got)  # a consistent oracle state: its entries are those of an upright block at that yaw
    torch.testing.assert_close(want[:, 6:], again[:, 6:], atol=1e-5, rtol=0)


def test_an_averaged_quaternion_is_replaced_and_batches_keep_their_shape():
    canonical = SymmetricYaw(LAYOUT, {PREFIX: 4})
    pose = _pose(torch.tensor([0.3]))
    blurred = pose.clone()
    blurred[:, 6:13] = 0.1  # what a readout that cannot tell the four yaws regresses to
    torch.testing.assert_close(canonical(blurred), canonical(pose), atol=1e-6, rtol=0)
    assert canonical(_pose(torch.zeros(6)).view(2, 3, 16)).shape == (2, 3, 16)


@pytest.mark.parametrize("orders, match", [({PREFIX: 1}, "expected an order n >= 2"),
                                           ({PREFIX: 3}, "no cos3yaw and sin3yaw entries"),
                                           ({"oracle/plate/joint": 4}, "no cos4yaw")])
def test_bad_symmetries_are_refused(orders, match):
    with pytest.raises(ValueError, match=match):
        SymmetricYaw(LAYOUT, orders)


def test_the_aloha_oracle_env_serves_its_tasks_symmetries():
    from geoalign_rl.tasks import make_env

    for task, want in (("aloha/plate_top", {PREFIX: 4}), ("aloha/transparent_bottle", {"oracle/ice_cube/joint": 4}),
                       ("aloha/clear_tape", {}), ("aloha/transfer_cube", {})):
        env = make_env(task, oracle=True, cameras=(), depth=False)
        try:
            assert env.oracle_yaw_symmetry == want, task
            SymmetricYaw(env.state_layout[14:], want)  # each names the entries it needs
        finally:
            env.close()


def test_on_plate_top_resets_the_rewritten_entries_are_those_of_the_yaw_modulo_a_quarter_turn():
    """The true oracle state of 10 resets: positions and the 4-fold harmonic pass; the quaternion and the
    k = 1, 2 harmonics become those of the block turned back into (-pi/4, pi/4]."""
    from geoalign_rl.tasks import make_env

    env = make_env("aloha/plate_top", oracle=True, cameras=(), depth=False)
    try:
        canonical = SymmetricYaw(env.state_layout[14:], env.oracle_yaw_symmetry)
        poses = torch.stack([env.reset(seed=s)[keys.STATE][14:].float() for s in range(10)])  # [10, 16]
    finally:
        env.close()
    out = canonical(poses)
    yaw = torch.atan2(poses[:, -1], poses[:, -2]) / 4  # the true yaw, turned into (-pi/4, pi/4]
    torch.testing.assert_close(out[:, :6], poses[:, :6])
    torch.testing.assert_close(out[:, -2:], poses[:, -2:], atol=1e-6, rtol=0)
    torch.testing.assert_close(out[:, 6:], _pose(yaw)[:, 6:], atol=1e-5, rtol=0)
    assert (poses[:, 6:13] - out[:, 6:13]).abs().max() > 0.1  # some resets were turned
