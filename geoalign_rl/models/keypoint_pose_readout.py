"""``KeypointPoseReadout``: the task objects' poses from spatial-softmax keypoints of the camera images.

The token readout (:class:`~geoalign_rl.models.object_pose_readout.ObjectPoseReadout`) pools the
semantic tokens, one per 16x16 patch at the cpu preset (7x7 per 112x112 view), and on
``aloha/transfer_cube`` it places the cube 2-2.5 cm off at the start of a held-out episode
(``benchmarks/readout_by_step.py``, ``benchmarks/LADDER.md`` rung 2), about the cube's own size: the
first reach misses. Where a pixel policy must say *where* something is, visuomotor learning reads
positions off a feature map with a spatial softmax (Levine, Finn et al., JMLR 2016, "End-to-end
training of deep visuomotor policies"; Finn et al., ICRA 2016, "Deep spatial autoencoders"; the
``SpatialSoftmax`` of robomimic and Diffusion Policy): each of ``K`` feature channels becomes a
probability map over the pixels, and its expected image coordinates are a keypoint, continuous and
finer than the map's own grid.

This readout does that on its own small convolutional trunk (it reads the images, not the semantic
tokens, so only its loss trains it and any semantic encoder, a VLM included, can sit beside it):
three 3x3 convolutions (stride 2, 2, 1) with channel LayerNorm and GELU, ``[3, S, S] -> [width, S/4,
S/4]`` (28x28 for a 112x112 view), a 1x1 convolution to ``num_keypoints`` maps, a spatial softmax with
a learned temperature per keypoint, and an MLP from the ``V x K`` keypoints ``(x, y)`` in [-1, 1] to
the poses, normalized as every readout is (:class:`PoseNormalization`). With ``rays`` the MLP also reads
each keypoint as a world ray, its camera's centre and the unit direction through it (from each view's
intrinsics and extrinsics, :meth:`KeypointPoseReadout.rays_of`): a fixed camera's rays are a fixed function
of its keypoints, but a wrist camera's keypoints say where a thing is in the world only with that camera's
pose, which moves with the arm. Training may also pull keypoint
``i`` of each view to object ``i``'s true centre projected there (``TrainConfig.pose_keypoint_weight``;
:meth:`KeypointPoseReadout.keypoint_coordinates` maps the projection's pixels to the keypoints' coordinates).

Example:
    >>> import torch
    >>> readout = KeypointPoseReadout(num_views=2, pose_dim=5, num_keypoints=4, width=8, hidden=16)
    >>> images = torch.randint(0, 256, (3, 2, 3, 32, 32), dtype=torch.uint8)
    >>> readout(images).shape  # normalized poses
    torch.Size([3, 5])
    >>> readout.keypoints(images).shape  # [B, V, K, (x, y)], each in [-1, 1]
    torch.Size([3, 2, 4, 2])
"""

from __future__ import annotations

import math

import torch
from torch import nn

from geoalign_rl.models.object_pose_readout import PoseNormalization
from geoalign_rl.models.semantic_encoder import ChannelLayerNorm

__all__ = ["KeypointPoseReadout", "SpatialSoftmax"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class SpatialSoftmax(nn.Module):
    """``maps [N, K, h, w] -> keypoints [N, K, 2]``: the expected ``(x, y)`` of ``softmax(maps / T)``
    over the pixels, pixel centres spanning [-1, 1] (``x`` left to right, ``y`` top to bottom), with a
    learned temperature ``T`` per keypoint, started at ``temperature`` (0.1: a map of near-zero logits at
    1 is almost uniform and its keypoint starts at the centre; single runs of the readout alone on
    transfer_cube favoured 0.1 at 400 steps and 1 at 1,500, so no measured advantage either way:
    benchmarks/LADDER.md rung 2, "A keypoint readout").

    Example:
        >>> import torch
        >>> maps = torch.full((1, 1, 5, 5), -1e4); maps[0, 0, 4, 0] = 0.0  # bottom-left pixel
        >>> SpatialSoftmax(1, temperature=1.0)(maps)
        tensor([[[-1.,  1.]]], grad_fn=<StackBackward0>)
    """

    def __init__(self, num_keypoints: int, temperature: float = 0.1):
        super().__init__()
        self.log_temperature = nn.Parameter(torch.full((num_keypoints,), math.log(temperature)))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        N, K, h, w = maps.shape
        logits = maps.float().flatten(2) / self.log_temperature.exp()[:, None]  # [N, K, h*w]
        p = logits.softmax(dim=-1).view(N, K, h, w)  # [N, K, h, w]
        xs = torch.linspace(-1.0, 1.0, w, device=maps.device)  # [w]
        ys = torch.linspace(-1.0, 1.0, h, device=maps.device)  # [h]
        x = (p.sum(dim=2) * xs).sum(dim=-1)  # [N, K]
        y = (p.sum(dim=3) * ys).sum(dim=-1)  # [N, K]
        return torch.stack([x, y], dim=-1)  # [N, K, 2]


class KeypointPoseReadout(PoseNormalization):
    """``images uint8 [B, V, 3, H, W] -> poses [B, pose_dim]`` (normalized by the fitted statistics).

    Args:
        num_views: cameras per sample (the MLP reads every view's keypoints).
        pose_dim: number of pose entries predicted (ALOHA's oracle layout: 13 per free object).
        num_keypoints: spatial-softmax keypoints per view (``K``), shared trunk across views.
        width: channels of the trunk's last two convolutions (the first has half).
        hidden: width of the MLP's two hidden layers.
        rays: the MLP also reads each keypoint's world ray (``forward`` then needs each view's calibration).
    """

    def __init__(self, num_views: int, pose_dim: int, num_keypoints: int = 16, width: int = 16, hidden: int = 256,
                 rays: bool = False):
        super().__init__(pose_dim)
        if num_views < 1:
            raise ValueError(f"num_views={num_views} is invalid: the keypoint readout needs at least one camera")
        if num_keypoints < 1 or width < 2:
            raise ValueError(f"num_keypoints={num_keypoints}, width={width} are invalid: expected >= 1 and >= 2")
        self.num_views, self.rays = num_views, bool(rays)
        half = width // 2
        self.trunk = nn.Sequential(  # [N, 3, S, S] -> [N, width, S/4, S/4]
            nn.Conv2d(3, half, kernel_size=3, stride=2, padding=1), ChannelLayerNorm(half), nn.GELU(),
            nn.Conv2d(half, width, kernel_size=3, stride=2, padding=1), ChannelLayerNorm(width), nn.GELU(),
            nn.Conv2d(width, width, kernel_size=3, stride=1, padding=1), ChannelLayerNorm(width), nn.GELU(),
        )
        self.to_maps = nn.Conv2d(width, num_keypoints, kernel_size=1)  # [N, K, S/4, S/4]
        self.spatial_softmax = SpatialSoftmax(num_keypoints)
        self.mlp = nn.Sequential(
            nn.Linear(num_views * num_keypoints * (8 if rays else 2), hidden), nn.GELU(),  # (x, y) [+ centre, direction]
            nn.Linear(hidden, hidden), nn.GELU(),
            nn.Linear(hidden, pose_dim),
        )
        self.register_buffer("pixel_mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def keypoints(self, images: torch.Tensor) -> torch.Tensor:
        """``images uint8 [B, V, 3, H, W] -> [B, V, K, 2]``: each view's keypoints ``(x, y)`` in [-1, 1]."""
        B, V = images.shape[:2]
        if V != self.num_views:
            raise ValueError(f"got {V} views: the keypoint readout was built for {self.num_views}")
        x = (images.flatten(0, 1).float() / 255.0 - self.pixel_mean) / self.pixel_std  # [B*V, 3, H, W]
        x = x.contiguous(memory_format=torch.channels_last)  # oneDNN's faster NHWC convolutions on a CPU
        maps = self.to_maps(self.trunk(x))  # [B*V, K, H/4, W/4]
        return self.spatial_softmax(maps).view(B, V, -1, 2)  # [B, V, K, 2]

    def forward(self, images: torch.Tensor, return_keypoints: bool = False, intrinsics: torch.Tensor | None = None,
                extrinsics: torch.Tensor | None = None):
        """``[B, pose_dim]`` normalized poses (and the keypoints ``[B, V, K, 2]`` with ``return_keypoints``).
        With ``rays``: ``intrinsics [B, V, 3, 3]`` and ``extrinsics [B, V, 4, 4]`` (world -> camera, OpenCV) too."""
        keypoints = self.keypoints(images)  # [B, V, K, 2]
        features = keypoints
        if self.rays:
            if intrinsics is None or extrinsics is None:
                raise ValueError("this keypoint readout reads world rays (rays=True): it needs each view's intrinsics "
                                 "and extrinsics (the env's camera parameters)")
            features = torch.cat([keypoints, self.rays_of(keypoints, images.shape[-2:], intrinsics, extrinsics)], -1)
        poses = self.mlp(features.flatten(1).to(keypoints.dtype))  # [B, pose_dim]
        return (poses, keypoints) if return_keypoints else poses

    @classmethod
    def rays_of(cls, keypoints: torch.Tensor, image_size, intrinsics: torch.Tensor, extrinsics: torch.Tensor) -> torch.Tensor:
        """``keypoints [B, V, K, 2]`` (the spatial softmax's ``(x, y)``) -> ``[B, V, K, 6]``: each one's world ray,
        its camera's centre and the unit direction through it, from ``intrinsics [B, V, 3, 3]`` and
        ``extrinsics [B, V, 4, 4]`` (world -> camera, OpenCV). In float32 (a bfloat16 ray is millimetres off).

        >>> K = torch.tensor([[100.0, 0, 56], [0, 100.0, 56], [0, 0, 1]]).expand(1, 1, 3, 3)
        >>> E = torch.eye(4).expand(1, 1, 4, 4).clone(); E[..., 2, 3] = 2.0   # the camera 2 m behind the origin
        >>> xy = KeypointPoseReadout.keypoint_coordinates(torch.tensor([66.0, 56.0]), (112, 112))  # 10 px right
        >>> [round(v, 4) + 0.0 for v in KeypointPoseReadout.rays_of(xy.view(1, 1, 1, 2), (112, 112), K, E).flatten().tolist()]
        [0.0, 0.0, -2.0, 0.0995, 0.0, 0.995]
        """
        with torch.autocast(keypoints.device.type, enabled=False):
            uv = cls.keypoint_pixels(keypoints.float(), tuple(image_size))  # [B, V, K, 2]
            ones = torch.ones_like(uv[..., :1])
            d_cam = torch.cat([uv, ones], -1) @ torch.linalg.inv(intrinsics.float()).transpose(-1, -2)  # [B, V, K, 3]
            R, t = extrinsics[..., :3, :3].float(), extrinsics[..., :3, 3].float()  # [B, V, 3, 3], [B, V, 3]
            d_world = torch.nn.functional.normalize(d_cam @ R, dim=-1)  # R^T d per row: [B, V, K, 3]
            centre = -(R.transpose(-1, -2) @ t[..., None])[..., 0]  # [B, V, 3]: -R^T t
            return torch.cat([centre[:, :, None].expand_as(d_world), d_world], -1)  # [B, V, K, 6]

    STRIDE = 4  # the trunk's: map cell j is centred on image pixel 4 j (two 3x3 convolutions of stride 2, padding 1;
    #            a test checks it against the trunk)

    @classmethod
    def keypoint_coordinates(cls, uv: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
        """``uv [..., 2]``, continuous image coordinates (``u`` right, ``v`` down; pixel ``i`` spans ``[i, i + 1]``,
        OpenCV's projection) of an ``image_size = (H, W)`` view -> the keypoints' ``(x, y)`` there: the
        spatial softmax's coordinates, -1 and 1 at the centres of the map's first and last cells.

        >>> KeypointPoseReadout.keypoint_coordinates(torch.tensor([[0.5, 0.5], [108.5, 56.5]]), (112, 112))
        tensor([[-1.0000, -1.0000],
                [ 1.0000,  0.0370]])
        """
        out = []
        for c, size in zip(uv.unbind(-1), (image_size[1], image_size[0])):
            out.append(-1.0 + 2.0 * (c - 0.5) / (cls.STRIDE * (cls._cells(size) - 1)))
        return torch.stack(out, dim=-1)

    @classmethod
    def keypoint_pixels(cls, xy: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
        """The inverse of :meth:`keypoint_coordinates`: keypoints ``(x, y) [..., 2]`` -> image coordinates ``uv``.

        >>> KeypointPoseReadout.keypoint_pixels(torch.tensor([[-1.0, -1.0], [1.0, 0.0]]), (112, 112))
        tensor([[  0.5000,   0.5000],
                [108.5000,  54.5000]])
        """
        out = []
        for c, size in zip(xy.unbind(-1), (image_size[1], image_size[0])):
            out.append(0.5 + (c + 1.0) / 2.0 * cls.STRIDE * (cls._cells(size) - 1))
        return torch.stack(out, dim=-1)

    @staticmethod
    def _cells(size: int) -> int:
        return -(-(-(-size // 2)) // 2)  # ceil(ceil(size / 2) / 2): the map's cells along an axis of the view
