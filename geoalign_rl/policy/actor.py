"""``make_policy``: the GeoAlign actor as a TorchRL ``TensorDictSequential``.

Every model module is wrapped once as a ``TensorDictModule``; the named children run in order::

    preprocess  STATE                                   -> STATE_NORMALIZED        (StateNormalizer)
    gep         image_key(cam) per camera               -> GEP_FEATURES, GEO_GRID  (GEPEncoder)
    aligner     GEO_GRID, STATE_NORMALIZED              -> GEO_TOKENS, GEO_ATTENTION (StateQueryAligner)
    semantic    INSTRUCTION, image_key(cam) per camera  -> VLM_TOKENS, VLM_MASK    (SemanticEncoder)
    pose        VLM_*, STATE_NORMALIZED                 -> OBJECT_POSE_NORMALIZED, HEAD_STATE (ObjectPoseReadout;
                with pose_readout="keypoints": image_key(cam) per camera, STATE_NORMALIZED, KeypointPoseReadout,
                and POSE_KEYPOINTS out too)
    head        STATE_NORMALIZED (HEAD_STATE with pose), VLM_*, GEO_TOKENS, [FLOW_NOISE] -> ACTION_CHUNK_NORMALIZED (FlowMatchingHead)
    postprocess ACTION_CHUNK_NORMALIZED, STATE          -> ACTION_CHUNK (ActionCodec: absolute targets)

``rgb_only`` has no ``gep`` and ``aligner``; ``pose`` exists only with ``config.object_pose_dim > 0``.
With ``config.head_reads_images=False`` the ``semantic`` stage encodes the instruction alone (it reads
``STATE`` for the batch shape, as in a camera-less actor), so only the keypoint readout sees the images.
With ``use_cached_features=True`` the ``gep`` stage reads
precomputed frozen GEP features from ``GEP_FEATURES`` (``[*B, V, 96, h, w]``) and only runs the
trainable projection, so a frozen-GEP training run never executes the DA-V2 backbone.

Initial noise: when ``FLOW_NOISE`` (``[*B, H, A]``) is in the input it is used as the sampler's
starting point (RL fine-tuning needs this); otherwise it follows ``config.initial_noise``:

* ``"gaussian"`` (the paper's: the flow starts from ``N(0, I)``): under a deterministic exploration
  type (``ExplorationType.DETERMINISTIC``/``MODE``/``MEAN``, what evaluation uses) each row's noise
  comes from a generator seeded with the episode's ``SEED`` (-1 when the input has none) and the
  bytes of the current raw state, so the actor is repeatable and an episode stays a function of its
  seed while every chunk gets fresh noise; otherwise from the global RNG;
* ``"zeros"``: the flow starts at the origin under a deterministic exploration type (Gaussian from
  the global RNG otherwise), the project's convention before the paper's default was adopted;
* ``"episode"``: as ``"gaussian"``, but seeded by the episode's ``SEED`` alone: every chunk of an
  episode starts from the same draw, so successive chunks pick the same mode of a multimodal action
  distribution (Gaussian from the global RNG under a random exploration type).

The actor never writes ``FLOW_NOISE`` back, so stale noise cannot be carried from one rollout step
to the next.

Only ``ACTION_CHUNK`` is returned by default; ``keep_intermediates=True`` keeps every stage's output
(e.g. ``GEO_ATTENTION`` for the attention diagnostics).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> cfg = tiny_config()
    >>> actor = make_policy(cfg, variant="geoalign")
    >>> list(actor.module.keys())
    ['preprocess', 'gep', 'aligner', 'semantic', 'head', 'postprocess']
    >>> td = TensorDict({keys.image_key(c): torch.zeros(2, 3, 28, 28, dtype=torch.uint8) for c in cfg.camera_names}, [2])
    >>> td[keys.STATE] = torch.zeros(2, cfg.state_dim)
    >>> td[keys.INSTRUCTION] = "pick the cube"
    >>> actor(td)[keys.ACTION_CHUNK].shape
    torch.Size([2, 4, 3])
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential, dispatch
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from geoalign_rl import keys
from geoalign_rl.models.flow_matching_head import FlowMatchingHead
from geoalign_rl.models.gep_encoder import GEPEncoder
from geoalign_rl.models.instruction_encoder import InstructionEncoder
from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout
from geoalign_rl.models.object_pose_readout import ObjectPoseReadout
from geoalign_rl.models.semantic_encoder import SemanticEncoder, build_semantic_encoder
from geoalign_rl.models.state_query_aligner import StateQueryAligner
from geoalign_rl.policy.config import TINY_COMPONENTS, VARIANTS, GeoAlignConfig
from geoalign_rl.policy.input_check import check_observation
from geoalign_rl.policy.processor import PolicyProcessor

__all__ = ["make_policy", "GeoAlignActor", "tiny_config", "TINY_COMPONENTS", "GEPStage", "AlignerStage", "SemanticStage",
           "PoseStage", "HeadStage"]

_DETERMINISTIC = (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN, ExplorationType.MEDIAN)


def tiny_config(**overrides: Any) -> GeoAlignConfig:
    """``GeoAlignConfig.from_preset("tiny", **overrides)``: the tiny test policy (2 views at 28x28, 3-D
    actions, H=4); a component dict is merged into the tiny component. ``TINY_COMPONENTS`` (its
    component sizes) is re-exported here for the callers that import it from this module."""
    return GeoAlignConfig.from_preset("tiny", **overrides)


def _flatten_batch(x: torch.Tensor, event_dims: int) -> tuple[torch.Tensor, torch.Size]:
    """``[*B, *event] -> [N, *event]`` (an unbatched input gets ``N = 1``) and the leading shape ``B``."""
    lead = x.shape[: x.dim() - event_dims]
    return x.reshape(-1, *x.shape[x.dim() - event_dims :]), lead


class GEPStage(nn.Module):
    """Plumbing around :class:`GEPEncoder`: stacks the camera images (or takes cached features)."""

    def __init__(self, encoder: GEPEncoder, use_cached_features: bool = False):
        super().__init__()
        self.encoder = encoder
        self.use_cached_features = use_cached_features

    def forward(self, *inputs: torch.Tensor):
        if self.use_cached_features:
            (features,) = inputs
            if features is None:
                raise KeyError(f"use_cached_features=True but {keys.GEP_FEATURES} is missing from the input")
            feats, lead = _flatten_batch(features, 4)  # [N, V, 96, h, w]
            phi = self.encoder.embed(feats)  # [N, V*h*w, d_g]
            return phi.reshape(*lead, *phi.shape[1:])
        images, lead = _flatten_batch(torch.stack(inputs, dim=-4), 4)  # [N, V, 3, H, W]
        feats = self.encoder.features(images)  # [N, V, 96, h, w]
        phi = self.encoder.embed(feats)  # [N, V*h*w, d_g]
        return feats.reshape(*lead, *feats.shape[1:]), phi.reshape(*lead, *phi.shape[1:])


class AlignerStage(nn.Module):
    """Plumbing around :class:`StateQueryAligner` for any leading batch shape."""

    def __init__(self, aligner: StateQueryAligner):
        super().__init__()
        self.aligner = aligner

    def forward(self, phi: torch.Tensor, state: torch.Tensor):
        s, lead = _flatten_batch(state, 1)  # [N, S]
        z, attn = self.aligner(phi.reshape(-1, *phi.shape[-2:]), s)  # [N, K, d_v], [N, heads, K, V, h, w]
        return z.reshape(*lead, *z.shape[1:]), attn.reshape(*lead, *attn.shape[1:])


def _instruction_list(instruction: Any, n: int) -> list[str]:
    """The ``n`` instruction strings of a batch (a single string is shared by the batch)."""
    if instruction is None:
        raise KeyError(f"the instruction {keys.INSTRUCTION!r} is missing from the input")
    if isinstance(instruction, str):
        return [instruction] * n
    flat: list[str] = []

    def walk(x):
        if isinstance(x, str):
            flat.append(x)
        elif hasattr(x, "tolist") and not isinstance(x, (list, tuple)):
            walk(x.tolist())
        else:
            for item in x:
                walk(item)

    walk(instruction)
    if len(flat) == 1 and n > 1:
        return flat * n
    if len(flat) != n:
        raise ValueError(f"got {len(flat)} instructions for a batch of {n}")
    return flat


class SemanticStage(nn.Module):
    """Plumbing around a :class:`SemanticEncoder`: instruction strings -> cached embeddings, stacked views.

    An actor whose head reads no image (no camera, or ``head_reads_images=False``) gives it the state instead,
    only for the batch shape.
    """

    def __init__(self, encoder: SemanticEncoder, instruction_encoder: InstructionEncoder):
        super().__init__()
        self.encoder = encoder
        self.instruction_encoder = instruction_encoder  # frozen, not an nn.Module: not in the state dict

    def forward(self, instruction: Any, *images: torch.Tensor):
        if self.encoder.num_views == 0:
            (state,) = images
            s, lead = _flatten_batch(state, 1)  # [N, S]
            x = s.new_zeros(s.shape[0], 0, 3, 1, 1, dtype=torch.uint8)  # [N, 0, 3, 1, 1] no view
        else:
            x, lead = _flatten_batch(torch.stack(images, dim=-4), 4)  # [N, V, 3, H, W]
        text = self.instruction_encoder(_instruction_list(instruction, x.shape[0]))  # [N, d_text]
        tokens, mask = self.encoder(x, text.to(x.device))  # [N, L_v, d_v], [N, L_v]
        return tokens.reshape(*lead, *tokens.shape[1:]), mask.reshape(*lead, *mask.shape[1:])


class PoseStage(nn.Module):
    """Plumbing around an object-pose readout: the predicted poses and the head's state input.

    It reads ``(VLM_TOKENS, VLM_MASK, STATE_NORMALIZED)`` for :class:`ObjectPoseReadout` or
    ``(image per camera..., STATE_NORMALIZED)`` for :class:`KeypointPoseReadout` (``reads_images``), with
    ``(intrinsic, extrinsic)`` per camera after the images for one that reads world rays (``rays``).
    The head reads ``[normalized state; predicted poses]`` with the prediction detached, so only the
    readout's own loss trains the readout and the predicted poses stay poses."""

    def __init__(self, readout: ObjectPoseReadout | KeypointPoseReadout):
        super().__init__()
        self.readout = readout
        self.reads_images = isinstance(readout, KeypointPoseReadout)
        self.rays = self.reads_images and readout.rays

    def forward(self, *inputs: torch.Tensor):
        *x, state = inputs
        if self.reads_images:
            V = self.readout.num_views
            x, calibration = x[:V], x[V:]
            images, lead = _flatten_batch(torch.stack(x, dim=-4), 4)  # [N, V, 3, H, W]
            cams = {}
            if self.rays:
                if any(c is None for c in calibration):
                    raise KeyError("the keypoint readout reads world rays: the camera intrinsics and extrinsics "
                                   "are missing (the env's camera_params)")
                N = images.shape[0]
                cams = {"intrinsics": torch.stack(calibration[0::2], dim=-3).reshape(N, V, 3, 3),
                        "extrinsics": torch.stack(calibration[1::2], dim=-3).reshape(N, V, 4, 4)}
            pose, keypoints = self.readout(images, return_keypoints=True, **cams)  # [N, P], [N, V, K, 2]
        else:
            vlm_tokens, vlm_mask = x
            tokens, lead = _flatten_batch(vlm_tokens, 2)  # [N, L_v, d_v]
            pose = self.readout(tokens, vlm_mask.reshape(tokens.shape[:2]))  # [N, P]
        head_state = torch.cat([state.reshape(pose.shape[0], -1), pose.detach()], dim=-1)  # [N, S + P]
        out = pose.reshape(*lead, -1), head_state.reshape(*lead, -1)
        return (*out, keypoints.reshape(*lead, *keypoints.shape[1:])) if self.reads_images else out


class HeadStage(nn.Module):
    """Plumbing around :class:`FlowMatchingHead`: builds ``C = [Z_vlm; Z_geo]`` and its mask, picks the noise."""

    def __init__(self, head: FlowMatchingHead, use_geometry: bool = True, initial_noise: str = "gaussian"):
        super().__init__()
        self.head = head
        self.use_geometry = use_geometry
        self.noise_mode = initial_noise

    @staticmethod
    def context(vlm_tokens: torch.Tensor, vlm_mask: torch.Tensor, geo_tokens: torch.Tensor | None):
        """``C [N, L_v + K, d_v]`` and its key-padding mask ``[N, L_v + K]`` (True = valid)."""
        if geo_tokens is None:
            return vlm_tokens, vlm_mask
        geo_mask = torch.ones(geo_tokens.shape[:2], dtype=torch.bool, device=geo_tokens.device)  # [N, K]
        return torch.cat([vlm_tokens, geo_tokens], dim=1), torch.cat([vlm_mask, geo_mask], dim=1)

    def initial_noise(self, raw_state: torch.Tensor, seed: torch.Tensor | None = None) -> torch.Tensor:
        """The sampler's starting point ``[n, H, A]`` for ``raw_state [n, S]`` (see the module docstring)."""
        n, device = raw_state.shape[0], raw_state.device
        shape = (n, self.head.horizon, self.head.action_dim)
        if exploration_type() not in _DETERMINISTIC:
            return torch.randn(shape, device=device)
        if self.noise_mode == "zeros":
            return torch.zeros(shape, device=device)
        seeds = [-1] * n if seed is None else seed.reshape(n).tolist()
        states = raw_state.detach().to("cpu", torch.float32).numpy()
        rows = []
        for episode_seed, s in zip(seeds, states):
            message = b"" if self.noise_mode == "episode" else s.tobytes()  # "episode": the seed alone
            digest = hashlib.blake2b(message, key=int(episode_seed).to_bytes(8, "little", signed=True),
                                     digest_size=8).digest()
            g = torch.Generator().manual_seed(int.from_bytes(digest, "little") & (2**63 - 1))
            rows.append(torch.randn(shape[1:], generator=g))
        return torch.stack(rows).to(device)  # [n, H, A]

    def forward(self, state, vlm_tokens, vlm_mask, *rest):
        """Inputs in ``make_policy``'s order: normalized state, VLM tokens and mask, [geometry tokens],
        then the optional flow noise, the raw state and the episode seed (both only for the initial noise)."""
        raw_state, seed = rest[-2:]
        rest = rest[:-2]
        geo_tokens, noise = rest if self.use_geometry else (None, *rest)
        if self.use_geometry and geo_tokens is None:
            raise KeyError(f"the head input {keys.GEO_TOKENS!r} is missing: run the aligner stage first")
        for name, value in (("state", state), ("vlm_tokens", vlm_tokens), ("vlm_mask", vlm_mask)):
            if value is None:
                raise KeyError(f"the head input {name!r} is missing: run the earlier stages of the actor first")
        s, lead = _flatten_batch(state, 1)  # [N, S]
        c, m = self.context(
            vlm_tokens.reshape(-1, *vlm_tokens.shape[-2:]),
            vlm_mask.reshape(-1, vlm_mask.shape[-1]),
            None if geo_tokens is None else geo_tokens.reshape(-1, *geo_tokens.shape[-2:]),
        )  # [N, L, d_v], [N, L]
        if noise is None:
            if raw_state is None:
                raise KeyError(f"the head input {keys.STATE!r} is missing: the initial noise is drawn per state")
            eps = self.initial_noise(raw_state.reshape(s.shape[0], -1), None if seed is None else seed.reshape(s.shape[0]))
        else:
            eps = noise.reshape(-1, *noise.shape[-2:])
        chunk = self.head(s, c, m, noise=eps)  # [N, H, A]
        return chunk.reshape(*lead, *chunk.shape[1:])


class GeoAlignActor(TensorDictSequential):
    """The composed actor; ``config`` is the resolved config (its ``variant`` is the one built).

    Its forward first checks the observation (:func:`~geoalign_rl.policy.input_check.check_observation`:
    uint8 images of ``config.image_size``, a finite state of ``config.state_dim``). Code that runs
    :meth:`conditioning_stages` itself (the training loss) skips that check.
    """

    config: GeoAlignConfig

    @dispatch(auto_batch_size=False)
    def forward(self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None,
                **kwargs: Any) -> TensorDictBase:
        check_observation(tensordict, self.config)
        return super().forward(tensordict, tensordict_out, **kwargs)

    @property
    def processor(self) -> PolicyProcessor:
        """The state/action processor of this actor (a view onto its preprocess/postprocess stages)."""
        return PolicyProcessor(state=self.stage(keys.PREPROCESS_STAGE), action=self.stage(keys.POSTPROCESS_STAGE))

    def set_inference(self, *, initial_noise: str | None = None, ensemble_decay: float | None = None,
                      replan_every: int | None = None) -> "GeoAlignActor":
        """Changes how the actor is deployed (not its weights): the sampler's initial noise and the
        chunk execution that :class:`~geoalign_rl.policy.replanning.ReplanningPolicy` reads from
        the config; ``None`` keeps a setting. Returns the actor."""
        changes = {k: v for k, v in (("initial_noise", initial_noise), ("ensemble_decay", ensemble_decay),
                                     ("replan_every", replan_every)) if v is not None}
        if changes:
            self.config = self.config.replace(**changes)  # checks the values
            self.stage(keys.HEAD_STAGE).noise_mode = self.config.initial_noise
        return self

    def stage(self, name: str) -> nn.Module:
        """The plain ``nn.Module`` of stage ``name`` (one of :data:`geoalign_rl.keys.STAGES`)."""
        return self.module[name].module

    @property
    def head_state_key(self):
        """The key of the head's state input: ``HEAD_STATE`` with an object-pose readout, else ``STATE_NORMALIZED``."""
        return keys.HEAD_STATE if keys.POSE_STAGE in self.module else keys.STATE_NORMALIZED

    def conditioning_stages(self) -> list[TensorDictModule]:
        """The stages that run before the head (what the training loss runs before ``head.velocity``)."""
        return [m for name, m in self.module.items() if name not in (keys.HEAD_STAGE, keys.POSTPROCESS_STAGE)]

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per stage, plus ``total`` and ``trainable`` (works on the meta device)."""
        counts = {name: sum(p.numel() for p in m.parameters()) for name, m in self.module.items()}
        counts["total"] = sum(p.numel() for p in self.parameters())
        counts["trainable"] = sum(p.numel() for g in self.parameter_groups() for p in g["params"])
        return counts

    def parameter_groups(self) -> list[dict[str, Any]]:
        """The trainable parameters as named optimizer groups, without rates: ``keys.POLICY_PARAMS``
        (everything else), in ``unfrozen_encoder`` ``keys.GEP_BACKBONE_PARAMS``, and with a keypoint
        object-pose readout ``keys.POSE_READOUT_PARAMS`` (the token readout stays in the policy group).
        Frozen parameters are left out. :meth:`TrainConfig.optimizer_groups
        <geoalign_rl.training.config.TrainConfig.optimizer_groups>` gives them their learning rates
        and weight decay."""
        named: dict[str, list[nn.Parameter]] = {}
        if keys.GEP_STAGE in self.module:
            named[keys.GEP_BACKBONE_PARAMS] = self.stage(keys.GEP_STAGE).encoder.parameter_groups()["backbone"]
        if keys.POSE_STAGE in self.module and self.stage(keys.POSE_STAGE).reads_images:
            named[keys.POSE_READOUT_PARAMS] = list(self.stage(keys.POSE_STAGE).readout.parameters())
        named = {k: [p for p in v if p.requires_grad] for k, v in named.items()}
        ids = {id(p) for v in named.values() for p in v}
        rest = [p for p in self.parameters() if p.requires_grad and id(p) not in ids]
        return [{"name": keys.POLICY_PARAMS, "params": rest}] + [{"name": k, "params": v} for k, v in named.items() if v]


def make_policy(
    config: GeoAlignConfig | str = "cpu",
    variant: str | None = None,
    *,
    use_cached_features: bool = False,
    keep_intermediates: bool = False,
) -> GeoAlignActor:
    """Builds the GeoAlign actor of ``variant`` (default: ``config.variant``).

    Args:
        config: a :class:`GeoAlignConfig` or a preset name (``"paper"``, ``"cpu"``, ``"tiny"``).
        variant: one of ``geoalign``, ``no_state_queries``, ``no_spatial_query``, ``rgb_only``,
            ``no_post_training``, ``unfrozen_encoder``.
        use_cached_features: the ``gep`` stage reads ``GEP_FEATURES`` instead of running the frozen
            backbone (not allowed for ``unfrozen_encoder``, whose backbone trains).
        keep_intermediates: also return every stage's outputs, not only ``ACTION_CHUNK``.

    To build the ``paper`` preset without allocating memory, call it under ``torch.device("meta")``.
    """
    if isinstance(config, str):
        config = GeoAlignConfig.from_preset(config)
    variant = config.variant if variant is None else variant
    if variant not in VARIANTS:
        raise ValueError(f"variant={variant!r} is invalid: expected one of {VARIANTS}")
    if use_cached_features and variant == "unfrozen_encoder":
        raise ValueError("use_cached_features=True is invalid for 'unfrozen_encoder': its GEP backbone trains, "
                         "so its features cannot be cached")
    instruction_encoder = InstructionEncoder(config.semantic.instruction_backend, config.semantic.instruction_dim)
    config = config.replace(
        variant=variant,
        semantic=config.semantic.replace(instruction_backend=instruction_encoder.backend),
    )
    image_keys = [keys.image_key(cam) for cam in config.camera_names]
    stages: OrderedDict[str, TensorDictModule] = OrderedDict()
    processor = PolicyProcessor(config.processor, config.state_dim, config.action_dim)
    stages[keys.PREPROCESS_STAGE] = TensorDictModule(processor.state, in_keys=[keys.STATE], out_keys=[keys.STATE_NORMALIZED])
    head_in = [keys.STATE_NORMALIZED, keys.VLM_TOKENS, keys.VLM_MASK]
    if config.uses_geometry():
        encoder = GEPEncoder(config.resolved_gep())
        gep = GEPStage(encoder, use_cached_features)
        if use_cached_features:
            stages[keys.GEP_STAGE] = TensorDictModule(gep, in_keys=[keys.GEP_FEATURES], out_keys=[keys.GEO_GRID])
        else:
            stages[keys.GEP_STAGE] = TensorDictModule(gep, in_keys=image_keys, out_keys=[keys.GEP_FEATURES, keys.GEO_GRID])
        aligner = StateQueryAligner(
            config.aligner,
            state_dim=config.state_dim,
            d_g=config.gep.d_g,
            d_v=config.d_v,
            num_views=len(config.camera_names),
            grid_size=encoder.grid_size,
            query_source=config.query_source(),
        )
        stages[keys.ALIGNER_STAGE] = TensorDictModule(
            AlignerStage(aligner), in_keys=[keys.GEO_GRID, keys.STATE_NORMALIZED], out_keys=[keys.GEO_TOKENS, keys.GEO_ATTENTION]
        )
        head_in.append(keys.GEO_TOKENS)
    head_images = image_keys if config.head_reads_images else []  # the views in the head's context
    semantic = build_semantic_encoder(config.semantic, len(head_images), config.d_v)
    stages[keys.SEMANTIC_STAGE] = TensorDictModule(
        SemanticStage(semantic, instruction_encoder), in_keys=[keys.INSTRUCTION, *(head_images or [keys.STATE])],
        out_keys=[keys.VLM_TOKENS, keys.VLM_MASK],
    )
    if config.object_pose_dim:  # the head reads the state and the poses predicted from the images
        if config.pose_readout == "keypoints":
            readout = KeypointPoseReadout(len(config.camera_names), config.object_pose_dim, rays=config.pose_keypoint_rays)
            calibration = [k(c) for c in config.camera_names for k in (keys.intrinsic_key, keys.extrinsic_key)]
            pose_in = [*image_keys, *(calibration if config.pose_keypoint_rays else []), keys.STATE_NORMALIZED]
        else:
            readout = ObjectPoseReadout(config.d_v, config.object_pose_dim, num_heads=config.semantic.num_heads)
            pose_in = [keys.VLM_TOKENS, keys.VLM_MASK, keys.STATE_NORMALIZED]
        pose_out = [keys.OBJECT_POSE_NORMALIZED, keys.HEAD_STATE]
        if config.pose_readout == "keypoints":  # its keypoints too (TrainConfig.pose_keypoint_weight supervises them)
            pose_out.append(keys.POSE_KEYPOINTS)
        stages[keys.POSE_STAGE] = TensorDictModule(PoseStage(readout), in_keys=pose_in, out_keys=pose_out)
        head_in[0] = keys.HEAD_STATE
    head_in += [keys.FLOW_NOISE, keys.STATE, keys.SEED]
    head = FlowMatchingHead(config.head, config.state_dim + config.object_pose_dim, config.action_dim, config.horizon,
                            config.d_v)
    # strict=False: FLOW_NOISE and SEED are optional (None when absent); HeadStage checks the required inputs.
    stages[keys.HEAD_STAGE] = TensorDictModule(HeadStage(head, config.uses_geometry(), config.initial_noise), in_keys=head_in,
                                      out_keys=[keys.ACTION_CHUNK_NORMALIZED], strict=False)
    stages[keys.POSTPROCESS_STAGE] = TensorDictModule(
        processor.action, in_keys=[keys.ACTION_CHUNK_NORMALIZED, keys.STATE], out_keys=[keys.ACTION_CHUNK]
    )
    selected: Sequence | None = None if keep_intermediates else [keys.ACTION_CHUNK]
    actor = GeoAlignActor(stages, selected_out_keys=selected)
    actor.config = config
    return actor
