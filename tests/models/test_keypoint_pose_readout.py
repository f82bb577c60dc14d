"""KeypointPoseReadout and SpatialSoftmax: coordinates, shapes, and that it learns where a thing is."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout, SpatialSoftmax
from tests.conftest import bright_square_batch


def test_spatial_softmax_gives_the_expected_coordinates():
    maps = torch.full((2, 2, 4, 6), -1e4)
    maps[0, 0, 0, 5] = 0.0  # top-right pixel: (x, y) = (1, -1)
    maps[0, 1, 3, 0] = 0.0  # bottom-left: (-1, 1)
    maps[1] = 0.0  # uniform: the centre
    maps[1, 1, :, :3] = 1e4  # the left half, uniformly: x = mean of the three left centres
    points = SpatialSoftmax(2)(maps)
    assert torch.allclose(points[0], torch.tensor([[1.0, -1.0], [-1.0, 1.0]]))
    assert torch.allclose(points[1, 0], torch.zeros(2), atol=1e-6)
    assert torch.allclose(points[1, 1], torch.tensor([-0.6, 0.0]), atol=1e-6)  # linspace(-1, 1, 6)[:3].mean()


def test_shapes_views_and_the_fitted_normalization():
    readout = KeypointPoseReadout(num_views=2, pose_dim=3, num_keypoints=4, width=8, hidden=16)
    images = torch.randint(0, 256, (5, 2, 3, 28, 36), dtype=torch.uint8)
    assert readout(images).shape == (5, 3)
    points = readout.keypoints(images)
    assert points.shape == (5, 2, 4, 2) and bool((points.abs() <= 1).all())
    poses = torch.tensor([[0.1, 0.5, 2.0], [0.3, 0.5, 4.0]])
    readout.fit(poses)
    assert torch.allclose(readout.denormalize(readout.normalize(poses)), poses)
    assert set(readout.state_dict()) >= {"mean", "std"}
    assert not any(k.startswith("pixel_") for k in readout.state_dict())  # constants, not saved
    with pytest.raises(ValueError, match="got 1 views"):
        readout(images[:, :1])
    with pytest.raises(ValueError, match="num_views=0"):
        KeypointPoseReadout(num_views=0, pose_dim=3)


def test_it_learns_the_position_of_a_bright_square_to_a_fraction_of_a_pixel_cell():
    """On images of one bright square the keypoint readout places it far better than the mean and
    within a fraction of its 4-pixel feature cell: the position a token readout must guess from a
    whole patch."""
    torch.manual_seed(0)
    readout = KeypointPoseReadout(num_views=1, pose_dim=2, num_keypoints=4, width=8, hidden=32)

    def batch(n, g):
        return bright_square_batch(n, g, low=3, high=29)

    g = torch.Generator().manual_seed(0)
    readout.fit(batch(512, g)[1])
    opt = torch.optim.Adam(readout.parameters(), lr=3e-3)
    for _ in range(300):
        images, xy = batch(64, g)
        loss = ((readout(images) - readout.normalize(xy)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    images, xy = batch(256, torch.Generator().manual_seed(1))
    with torch.no_grad():
        error = (readout.denormalize(readout(images)) - xy).norm(dim=-1).mean()
    baseline = (xy.mean(0) - xy).norm(dim=-1).mean()
    assert error < 0.1 * baseline and error < 2.0, (float(error), float(baseline))


def test_keypoint_coordinates_match_the_trunks_map():
    """The map cell count the coordinates assume is the trunk's, for even and odd sizes, and the centre of
    cell j (image pixel STRIDE j, continuous STRIDE j + 0.5) maps to the spatial softmax's j-th coordinate."""
    import torch

    from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout

    readout = KeypointPoseReadout(num_views=1, pose_dim=3, num_keypoints=2, width=4, hidden=8)
    for H, W in ((28, 28), (112, 112), (30, 41)):
        h, w = readout.trunk(torch.zeros(1, 3, H, W)).shape[-2:]
        js, ks = torch.arange(w).float(), torch.arange(h).float()
        uv = torch.stack([KeypointPoseReadout.STRIDE * js + 0.5, torch.full_like(js, KeypointPoseReadout.STRIDE * ks[-1] + 0.5)], -1)
        xy = KeypointPoseReadout.keypoint_coordinates(uv, (H, W))
        torch.testing.assert_close(xy[:, 0], torch.linspace(-1, 1, w))
        torch.testing.assert_close(xy[:, 1], torch.ones(w))


def _camera(position, look_at, f=90.0, size=112):
    """OpenCV intrinsic [3, 3] and world -> camera extrinsic [4, 4] of a camera at ``position`` looking at
    ``look_at`` (z forward, y down)."""
    position, look_at = torch.tensor(position), torch.tensor(look_at)
    z = torch.nn.functional.normalize(look_at - position, dim=0)
    x = torch.nn.functional.normalize(torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0])), dim=0)
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])  # rows: the camera axes in the world
    E = torch.eye(4)
    E[:3, :3], E[:3, 3] = R, -R @ position
    K = torch.tensor([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
    return K, E


def test_each_keypoints_ray_passes_through_the_point_it_sees_in_every_view():
    """rays_of inverts the projection: a world point projected into two cameras, its keypoints there give
    rays from each camera's centre that pass through the point (and keypoint_pixels inverts keypoint_coordinates)."""
    point = torch.tensor([0.1, 0.4, 0.06])
    cams = [_camera([0.0, 0.0, 0.8], [0.0, 0.45, 0.0]), _camera([0.3, 0.2, 0.3], [0.05, 0.45, 0.0])]
    K = torch.stack([c[0] for c in cams])[None]  # [1, 2, 3, 3]
    E = torch.stack([c[1] for c in cams])[None]  # [1, 2, 4, 4]
    p_cam = point.view(1, 1, 3) @ E[0, :, :3, :3].transpose(1, 2) + E[0, :, None, :3, 3]  # [2, 1, 3]
    uv = (p_cam @ K[0].transpose(1, 2))[..., :2] / p_cam[..., 2:]  # [2, 1, 2]
    xy = KeypointPoseReadout.keypoint_coordinates(uv, (112, 112))
    torch.testing.assert_close(KeypointPoseReadout.keypoint_pixels(xy, (112, 112)), uv)
    rays = KeypointPoseReadout.rays_of(xy[None], (112, 112), K, E)[0, :, 0]  # [2, 6]
    for (K_v, E_v), ray in zip(cams, rays):
        centre, direction = ray[:3], ray[3:]
        torch.testing.assert_close(centre, -E_v[:3, :3].T @ E_v[:3, 3])
        assert abs(float(direction.norm()) - 1.0) < 1e-5
        off = point - centre
        distance = (off - (off @ direction) * direction).norm()  # the point's distance from the ray
        assert float(distance) < 1e-5, float(distance)


def test_a_ray_readout_reads_the_calibration_and_refuses_to_run_without_it():
    torch.manual_seed(0)
    readout = KeypointPoseReadout(num_views=2, pose_dim=5, num_keypoints=4, width=8, hidden=16, rays=True)
    assert readout.mlp[0].in_features == 2 * 4 * 8
    images = torch.randint(0, 256, (3, 2, 3, 32, 32), dtype=torch.uint8)
    K, E = _camera([0.0, 0.0, 0.8], [0.0, 0.45, 0.0], size=32)
    intrinsics, extrinsics = K.expand(3, 2, 3, 3), E.expand(3, 2, 4, 4)
    poses = readout(images, intrinsics=intrinsics, extrinsics=extrinsics)
    assert poses.shape == (3, 5)
    moved = extrinsics.clone()
    moved[:, 1, :3, 3] += 0.1  # the second camera elsewhere: the same pixels mean other rays
    assert not torch.allclose(readout(images, intrinsics=intrinsics, extrinsics=moved), poses)
    with pytest.raises(ValueError, match="needs each view's intrinsics and extrinsics"):
        readout(images)
