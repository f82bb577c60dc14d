"""``FlowMatchingLoss``: the paper's policy loss as a TorchRL ``LossModule``.

Algorithm 1 of the paper: run the conditioning stages of the actor (processor, GEP, aligner,
semantic encoder), draw ``eps ~ N(0, I)`` and ``tau`` from the GR00T Beta time sampler, form
``x_tau = (1 - tau) eps + tau A``, predict the velocity with the head and regress it on ``A - eps``
with the action mask: ``sum(m (v - v*)^2) / sum(m)``. ``A`` is the dataset's absolute chunk mapped
through the actor's processor (relative deltas where configured, normalized); ``m`` is
``~action_is_pad`` when the batch has it. An actor with an object-pose readout
(``GeoAlignConfig.object_pose_dim``) also returns ``loss_pose``, the readout's error on the batch's
privileged poses (:data:`~geoalign_rl.keys.OBJECT_POSE`); with ``GeoAlignConfig.pose_teacher_prob``
> 0 a share of the samples' head reads those true poses (plus noise) instead of the readout's
prediction (teacher forcing). A keypoint readout with ``keypoint_objects`` also returns ``loss_keypoints``,
its keypoints' distance to the objects' projected centres.

The per-sample randomness (``eps``, ``tau``, the state-dropout and teacher-forcing draws) comes from the global RNG (or
``generator``), unless the batch already holds it: :meth:`FlowMatchingLoss.draw_sample_randomness`
draws it for a whole global batch from a generator, together with the mask normalizer, so that any
slice of that batch (a rank's share, a micro-batch) computes its part of the same loss. Data-parallel
training that averages the slices' gradients then matches one process on the whole batch.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> cfg = tiny_config()
    >>> loss_fn = FlowMatchingLoss(make_policy(cfg))
    >>> batch = TensorDict({keys.image_key(c): torch.zeros(2, 3, 28, 28, dtype=torch.uint8) for c in cfg.camera_names}, [2])
    >>> batch[keys.STATE] = torch.zeros(2, cfg.state_dim)
    >>> batch[keys.INSTRUCTION] = "pick the cube"
    >>> batch[keys.ACTION_CHUNK] = torch.zeros(2, cfg.horizon, cfg.action_dim)
    >>> out = loss_fn(batch)
    >>> out["loss_flow"].shape, bool(out["loss_flow"] > 0)
    (torch.Size([]), True)

    With the randomness drawn for the whole batch, the halves' losses average to the whole one:

    >>> batch = loss_fn.draw_sample_randomness(batch, torch.Generator().manual_seed(0))
    >>> torch.allclose(loss_fn(batch)["loss_flow"], (loss_fn(batch[:1])["loss_flow"] + loss_fn(batch[1:])["loss_flow"]) / 2)
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from geoalign_rl import keys
from geoalign_rl.models.flow import (
    discretize_time,
    interpolate,
    masked_flow_loss,
    sample_beta_time,
    sample_noise,
    target_velocity,
)
from geoalign_rl.policy.actor import GeoAlignActor

__all__ = ["FlowMatchingLoss"]


class FlowMatchingLoss(LossModule):
    """Flow-matching loss of a :class:`~geoalign_rl.policy.actor.GeoAlignActor`; returns ``loss_flow``.

    Args:
        actor: the actor built by :func:`geoalign_rl.make_policy` (its parameters are trained).
        generator: optional ``torch.Generator`` for the noise and the flow times (reproducible runs).
        pose_weight: weight of ``loss_pose``, the object-pose readout's regression on the batch's
            :data:`~geoalign_rl.keys.OBJECT_POSE` (normalized MSE; only for an actor with the readout).
        keypoint_objects: with a keypoint readout, the offset of each object's ``x`` in the pose whose centre
            supervises a keypoint: object ``i`` (``x, y, z`` in the world frame), projected into each camera with the
            batch's intrinsic and extrinsic (:func:`~geoalign_rl.keys.intrinsic_key`), is the target of keypoint
            ``i`` of that view where it lies in front of the camera and within the spatial softmax's reach
            (``loss_keypoints``, the mean squared distance in
            the keypoints' [-1, 1] coordinates, times ``keypoint_weight``).
        keypoint_weight: weight of ``loss_keypoints`` (> 0 exactly when ``keypoint_objects`` are given).
        pose_ignore: pose entries left out of ``loss_pose``, e.g. the ones an image cannot tell
            (:meth:`~geoalign_rl.policy.symmetric_yaw.SymmetricYaw.unobservable`); its mean is over the others,
            so each of them weighs more than without (``loss_pose`` of masked and unmasked runs differ in scale).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            state: raw proprioceptive state ``[*B, S]`` (the relative-action reference).
            action_chunk: absolute target chunk ``[*B, H, A]`` from the dataset.
            action_is_pad: ``[*B, H]`` True where a chunk step is padding (optional in the batch).
        """

        state: NestedKey = keys.STATE
        action_chunk: NestedKey = keys.ACTION_CHUNK
        action_is_pad: NestedKey = keys.ACTION_IS_PAD

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_flow"]  # and "loss_pose" for an actor with an object-pose readout (set per instance)

    def __init__(self, actor: GeoAlignActor, *, generator: torch.Generator | None = None, pose_weight: float = 1.0,
                 pose_ignore: Sequence[int] = (), keypoint_objects: Sequence[int] = (), keypoint_weight: float = 0.0):
        super().__init__()
        if not isinstance(actor, GeoAlignActor):
            raise TypeError(f"FlowMatchingLoss needs a GeoAlignActor from make_policy, got {type(actor).__name__}")
        if not (isinstance(pose_weight, (int, float)) and pose_weight >= 0):
            raise ValueError(f"pose_weight={pose_weight!r} is invalid: expected a weight >= 0")
        P = actor.config.object_pose_dim
        ignore = sorted(set(pose_ignore))
        if ignore and not (P and all(isinstance(i, int) and not isinstance(i, bool) for i in ignore)
                           and 0 <= ignore[0] and ignore[-1] < P and len(ignore) < P):
            raise ValueError(f"pose_ignore={list(pose_ignore)} is invalid: expected some of the readout's {P} pose "
                             "entries (0-based ints), not all" if P else
                             f"pose_ignore={list(pose_ignore)} is invalid for an actor without an object-pose readout: "
                             "expected none")
        objects = list(keypoint_objects)
        keypoints = keys.POSE_STAGE in actor.module and actor.stage(keys.POSE_STAGE).reads_images
        K = actor.stage(keys.POSE_STAGE).readout.to_maps.out_channels if keypoints else 0
        if (not isinstance(keypoint_weight, (int, float)) or keypoint_weight < 0 or bool(objects) != (keypoint_weight > 0)
                or (objects and not keypoints) or len(objects) > K
                or not all(isinstance(o, int) and not isinstance(o, bool) and 0 <= o <= P - 3 for o in objects)):
            raise ValueError(f"keypoint_objects={objects}, keypoint_weight={keypoint_weight!r} are invalid: expected a "
                             f"positive weight with at most {K} offsets in [0, {max(P - 3, 0)}] (each object's x in "
                             f"the {P}-entry pose) for a keypoint readout (pose_readout='keypoints'), or neither")
        self.keypoint_objects, self.keypoint_weight = objects, float(keypoint_weight)
        self.actor_network = actor
        self.generator = generator
        self.pose_weight = float(pose_weight)
        # [P] 1 for the entries loss_pose averages, 0 for the ignored ones (None: all); not in the state dict
        self.register_buffer("_pose_keep", None if not ignore else torch.ones(P).index_fill_(0, torch.tensor(ignore), 0.0),
                             persistent=False)
        if keys.POSE_STAGE in actor.module:
            self.out_keys = ["loss_flow", "loss_pose", *(["loss_keypoints"] if objects else [])]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        keys_ = {*self.actor_network.in_keys, self.tensor_keys.state, self.tensor_keys.action_chunk}
        keys_.discard(keys.FLOW_NOISE)  # optional inputs of the actor's sampler, not of the loss
        keys_.discard(keys.SEED)
        if keys.POSE_STAGE in self.actor_network.module:
            keys_.add(keys.OBJECT_POSE)
        if self.keypoint_objects:
            keys_.update(k(c) for c in self.actor_network.config.camera_names for k in (keys.intrinsic_key, keys.extrinsic_key))
        return sorted(keys_, key=str)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        actor = self.actor_network
        cfg = actor.config.head
        td = tensordict.copy()  # shallow: the stages' intermediates do not leak into the caller's batch
        for stage in actor.conditioning_stages():
            td = stage(td)
        head_stage = actor.stage(keys.HEAD_STAGE)
        state_n = td.get(actor.head_state_key)  # the normalized state (and the predicted object poses)
        actions = actor.processor.encode_actions(td.get(self.tensor_keys.action_chunk), td.get(self.tensor_keys.state))
        s = state_n.reshape(-1, state_n.shape[-1])  # [N, S] (or [N, S + P] with the readout)
        a = actions.reshape(-1, *actions.shape[-2:])  # [N, H, A]
        if actor.config.pose_teacher_prob > 0:
            s = self._teacher_forced(actor, s, tensordict)  # [N, S + P]
        vlm = td.get(keys.VLM_TOKENS)
        geo = td.get(keys.GEO_TOKENS, None)
        c, m = head_stage.context(
            vlm.reshape(-1, *vlm.shape[-2:]),
            td.get(keys.VLM_MASK).reshape(-1, vlm.shape[-2]),
            None if geo is None else geo.reshape(-1, *geo.shape[-2:]),
        )  # [N, L, d_v], [N, L]
        N, device = a.shape[0], a.device
        eps = tensordict.get(keys.LOSS_NOISE, None)
        tau = tensordict.get(keys.LOSS_TIME, None)
        keep = tensordict.get(keys.LOSS_STATE_KEEP, None)
        if eps is None:
            eps = sample_noise(a.shape, generator=self.generator)
        if tau is None:
            tau = sample_beta_time(N, alpha=cfg.beta_alpha, beta=cfg.beta_beta, s=cfg.beta_s, generator=self.generator)
        eps, tau = eps.reshape(a.shape).to(device), tau.reshape(N).to(device)  # [N, H, A], [N]
        drawn = {} if keep is None else {"state_keep": keep.reshape(N)}  # [N]
        x = interpolate(eps, a, tau)  # [N, H, A]
        v = head_stage.head.velocity(x, discretize_time(tau, cfg.num_buckets), s, c, m, **drawn)  # [N, H, A]
        pad = tensordict.get(self.tensor_keys.action_is_pad, None)
        mask = None if pad is None else ~pad.reshape(N, -1)  # [N, H]
        mask_mean = tensordict.get(keys.LOSS_MASK_MEAN, None)
        if mask_mean is None:
            loss = masked_flow_loss(v, target_velocity(eps, a), mask)
        else:  # normalized by the global batch's mask count, scaled to this slice's size
            err = (v - target_velocity(eps, a)) ** 2  # [N, H, A]
            if mask is not None:
                err = err * mask.unsqueeze(-1).to(err.dtype)  # [N, H, A]
            loss = err.sum() / (mask_mean.reshape(-1)[0].to(err.dtype) * N)
        out = {"loss_flow": loss}
        if keys.POSE_STAGE in actor.module:
            out["loss_pose"] = self.pose_weight * self._pose_loss(actor, td, tensordict)
        if self.keypoint_objects:
            out["loss_keypoints"] = self.keypoint_weight * self._keypoint_loss(actor, td, tensordict)
        return TensorDict(out, batch_size=[])

    def _teacher_forced(self, actor: GeoAlignActor, s: torch.Tensor, batch: TensorDictBase) -> torch.Tensor:
        """The head's state input ``s [N, S + P]`` with the predicted poses replaced, in a share
        ``pose_teacher_prob`` of the samples, by the batch's true poses (normalized) plus
        ``pose_teacher_noise`` Gaussian noise (GeoAlignConfig's teacher forcing)."""
        cfg = actor.config
        N, P = s.shape[0], cfg.object_pose_dim
        target = self._pose_target(batch).reshape(N, P)  # [N, P]
        true_n = actor.stage(keys.POSE_STAGE).readout.normalize(target).to(s.dtype)  # [N, P]
        teach = batch.get(keys.LOSS_POSE_TEACHER, None)
        noise = batch.get(keys.LOSS_POSE_NOISE, None)
        if teach is None:
            teach = torch.rand(N, generator=self.generator) < cfg.pose_teacher_prob
        if noise is None:
            noise = torch.randn(N, P, generator=self.generator)
        teach = teach.reshape(N, 1).to(s.device)  # [N, 1]
        taught = true_n + cfg.pose_teacher_noise * noise.reshape(N, P).to(s)  # [N, P]
        return torch.cat([s[:, :-P], torch.where(teach, taught, s[:, -P:])], dim=-1)  # [N, S + P]

    @staticmethod
    def _pose_target(batch: TensorDictBase) -> torch.Tensor:
        target = batch.get(keys.OBJECT_POSE, None)
        if target is None:
            raise KeyError(f"the policy has an object-pose readout but the batch has no {keys.OBJECT_POSE!r}: train it "
                           "on a store collected with --oracle (the poses are its training target)")
        return target.float()

    def _pose_loss(self, actor: GeoAlignActor, td: TensorDictBase, batch: TensorDictBase) -> torch.Tensor:
        """Mean squared error of the object-pose readout's prediction, on the normalized targets."""
        target = self._pose_target(batch)
        pred = td.get(keys.OBJECT_POSE_NORMALIZED).float()  # [*B, P]; float32 under autocast too
        target_n = actor.stage(keys.POSE_STAGE).readout.normalize(target)  # [*B, P]
        if self._pose_keep is None:
            return ((pred - target_n) ** 2).mean()
        # the mean over the kept entries: each weighs P / kept as much as without the mask
        return ((pred - target_n) ** 2 * self._pose_keep).sum(-1).mean() / self._pose_keep.sum()

    @torch.no_grad()
    def _keypoint_targets(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(targets [N, V, O, 2], supervised [N, V, O])``: each object's true centre projected into each view
        (OpenCV, the batch's calibration) in the keypoints' coordinates, and where it lies in front of the
        camera and within the spatial softmax's reach (the map's first to last cell centre). In float32
        (autocast off): a bfloat16 projection would move the targets by a fraction of a pixel."""
        actor = self.actor_network
        readout = actor.stage(keys.POSE_STAGE).readout
        pose = self._pose_target(batch)
        with torch.autocast(pose.device.type, enabled=False):
            N = pose[..., 0].numel()
            pose = pose.reshape(N, -1)  # [N, P]
            centres = torch.stack([pose[:, o:o + 3] for o in self.keypoint_objects], dim=1)  # [N, O, 3] world
            targets, supervised = [], []
            for cam in actor.config.camera_names:
                H, W = batch.get(keys.image_key(cam)).shape[-2:]
                K = batch.get(keys.intrinsic_key(cam)).reshape(N, 3, 3).float()
                E = batch.get(keys.extrinsic_key(cam)).reshape(N, 4, 4).float()
                p = centres @ E[:, :3, :3].transpose(1, 2) + E[:, None, :3, 3]  # [N, O, 3] camera frame (OpenCV)
                z = p[..., 2]  # [N, O]
                uv = (p @ K.transpose(1, 2))[..., :2] / z.clamp_min(1e-6)[..., None]  # [N, O, 2] pixels
                xy = readout.keypoint_coordinates(uv, (H, W))  # [N, O, 2]
                targets.append(xy)
                supervised.append((z > 0) & (xy.abs() <= 1).all(-1))
        return torch.stack(targets, dim=1), torch.stack(supervised, dim=1)

    def _keypoint_loss(self, actor: GeoAlignActor, td: TensorDictBase, batch: TensorDictBase) -> torch.Tensor:
        """Squared distance between keypoint ``i`` of each view and object ``i``'s projected centre there, summed
        over the supervised (sample, view, object) and divided by their number in the global batch
        (``LOSS_KEYPOINT_MEAN`` from :meth:`draw_sample_randomness`; without it, this batch's), so that the
        slices of a batch compute their shares of its loss."""
        kp = td.get(keys.POSE_KEYPOINTS).float()  # [*B, V, K, 2]
        N, O = kp[..., 0, 0, 0].numel(), len(self.keypoint_objects)
        kp = kp.reshape(N, len(actor.config.camera_names), -1, 2)[:, :, :O]  # [N, V, O, 2]
        target, supervised = self._keypoint_targets(batch)  # [N, V, O, 2], [N, V, O]
        mean = batch.get(keys.LOSS_KEYPOINT_MEAN, None)
        count = supervised.sum().float() if mean is None else mean.reshape(-1)[0].float() * N
        return (((kp - target) ** 2).sum(-1) * supervised).sum() / count.clamp_min(1.0)

    @torch.no_grad()
    def draw_sample_randomness(self, batch: TensorDictBase, generator: torch.Generator) -> TensorDictBase:
        """Writes the loss's per-sample randomness for the whole ``batch [N]`` into it, from ``generator``.

        Sets :data:`~geoalign_rl.keys.LOSS_NOISE`, :data:`~geoalign_rl.keys.LOSS_TIME`,
        :data:`~geoalign_rl.keys.LOSS_STATE_KEEP` and :data:`~geoalign_rl.keys.LOSS_MASK_MEAN` (the
        number of unpadded entries per sample of this batch, the loss normalizer of every slice).
        The loss of any slice ``batch[i:j]`` is then its share of the loss of ``batch``: the mean of
        the slices' losses, weighted by their sizes, is the whole batch's loss.
        (See the module example.)
        """
        if batch.batch_dims != 1:
            raise ValueError(f"draw_sample_randomness needs a batch with one batch dim, got batch_size={batch.batch_size}")
        cfg = self.actor_network.config
        head = cfg.head
        N, H, A = batch.batch_size[0], cfg.horizon, cfg.action_dim
        batch.set(keys.LOSS_NOISE, sample_noise((N, H, A), generator=generator))
        batch.set(keys.LOSS_TIME, sample_beta_time(N, alpha=head.beta_alpha, beta=head.beta_beta, s=head.beta_s,
                                                   generator=generator))
        batch.set(keys.LOSS_STATE_KEEP, torch.rand(N, generator=generator) >= head.state_dropout)
        if cfg.pose_teacher_prob > 0:  # drawn only then, so runs without it keep their random streams
            batch.set(keys.LOSS_POSE_TEACHER, torch.rand(N, generator=generator) < cfg.pose_teacher_prob)
            batch.set(keys.LOSS_POSE_NOISE, torch.randn(N, cfg.object_pose_dim, generator=generator))
        pad = batch.get(self.tensor_keys.action_is_pad, None)
        entries = torch.tensor(float(N * H * A)) if pad is None else (~pad.reshape(N, -1)).sum().float() * A
        if entries <= 0:
            raise ValueError("the action mask selects no entry: every chunk step of the batch is padding")
        batch.set(keys.LOSS_MASK_MEAN, (entries / N).expand(N).clone())
        if self.keypoint_objects:  # the supervised keypoints of the whole batch: every slice divides by it
            supervised = self._keypoint_targets(batch)[1].sum().float()
            batch.set(keys.LOSS_KEYPOINT_MEAN, (supervised / N).expand(N).clone())
        return batch
