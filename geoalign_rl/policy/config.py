"""``GeoAlignConfig``: the whole policy in one config, composing the component configs.

``GeoAlignConfig.from_preset(name)`` builds every component from its own preset of the same name
(``GEPConfig``, ``AlignerConfig``, ``SemanticConfig``, ``FlowHeadConfig``, ``ProcessorConfig``; the
``tiny`` policy shrinks the ``cpu`` components), then applies the policy-level preset and the
overrides. A component override can be a config instance or a dict of field overrides merged into
that component's preset.

``GeoAlignConfig.for_env(env, preset, variant, **overrides)`` is the same with the observation and
action interface read from an environment: cameras, image size, state layout, action dim, GEP
views, and which action dims are predicted relative to the state (from ``env.action_layout``).

The optimizer settings (learning rate, weight decay, the GEP backbone's rate in
``unfrozen_encoder``) are not the policy's: :class:`~geoalign_rl.training.config.TrainConfig` owns
them. Configs saved before that still hold ``lr``, ``weight_decay`` and ``gep_lr``; loading drops them
(:attr:`GeoAlignConfig.RETIRED_FIELDS`).

The ``variant`` field selects one of the paper's controlled variants (Section "Experiments" and
Appendix "Baselines"): ``geoalign`` (full model), ``no_state_queries`` (learned query slots),
``no_spatial_query`` (global average pooling into static tokens), ``rgb_only`` (no geometry
branch), ``no_post_training`` (GEP weights as loaded before post-training: ``gep_base_checkpoint``)
and ``unfrozen_encoder`` (the GEP backbone trains, at ``TrainConfig.encoder_lr_scale`` times the lr).

Example:
    >>> cfg = GeoAlignConfig.from_preset("cpu")
    >>> cfg.camera_names, cfg.gep.num_views, cfg.horizon
    (('cam_high', 'cam_right_wrist'), 2, 16)
    >>> cfg.resolved_gep("no_post_training").checkpoint is None  # no base weights configured
    True
    >>> GeoAlignConfig.from_preset("paper").head.depth
    32
    >>> tiny = GeoAlignConfig.from_preset("tiny", head={"depth": 1})  # merged into the tiny head
    >>> tiny.camera_names, tiny.action_dim, tiny.horizon, tiny.head.depth, tiny.head.width
    (('cam_a', 'cam_b'), 3, 4, 1, 16)
    >>> # state only (no camera): the rgb_only network on the state and the instruction
    >>> GeoAlignConfig.from_preset("cpu", variant="rgb_only", camera_names=(), oracle_state=True).camera_names
    ()
    >>> GeoAlignConfig.from_preset("cpu", variant="nope")
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: GeoAlignConfig.variant='nope' is invalid: expected one of ('geoalign', 'no_state_queries', 'no_spatial_query', 'rgb_only', 'no_post_training', 'unfrozen_encoder')
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.models.flow_matching_head import FlowHeadConfig
from geoalign_rl.models.gep_encoder import GEPConfig
from geoalign_rl.models.semantic_encoder import SemanticConfig
from geoalign_rl.models.state_query_aligner import AlignerConfig
from geoalign_rl.policy.processor import ProcessorConfig, relative_dims_for_layouts

__all__ = ["GeoAlignConfig", "VARIANTS", "TINY_COMPONENTS", "POSE_READOUTS"]

INITIAL_NOISE = ("gaussian", "zeros", "episode")  # GeoAlignConfig.initial_noise
POSE_READOUTS = ("tokens", "keypoints")  # what an object-pose readout reads (GeoAlignConfig.pose_readout)
VARIANTS = ("geoalign", "no_state_queries", "no_spatial_query", "rgb_only", "no_post_training", "unfrozen_encoder")

# variant -> the aligner's query source (rgb_only has no aligner)
QUERY_SOURCE = {
    "geoalign": "state",
    "no_state_queries": "learned",
    "no_spatial_query": "pooled",
    "no_post_training": "state",
    "unfrozen_encoder": "state",
}

_COMPONENTS = {
    "gep": GEPConfig,
    "aligner": AlignerConfig,
    "semantic": SemanticConfig,
    "head": FlowHeadConfig,
    "processor": ProcessorConfig,
}

# The attributes GeoAlignConfig.for_env and check_env read from an environment (``action_layout`` is optional).
ENV_INTERFACE = ("camera_names", "image_size", "state_layout", "action_dim")

# Component sizes of the tiny policy (28x28 GEP and 32x32 semantic input, widths of 16): overrides of the
# cpu components that keep every stage but make it cheap. The "tiny" preset puts a toy interface around them.
TINY_COMPONENTS: dict[str, Any] = dict(
    d_v=16,
    gep={"image_size": 28, "d_g": 16, "precision": "float32"},
    aligner={"num_queries": 4, "num_heads": 2, "state_hidden": 16},
    semantic={"image_size": 32, "patch_size": 16, "width_layers": 1, "num_heads": 2, "num_instruction_tokens": 2,
              "instruction_backend": "hashing", "instruction_dim": 32},
    head={"width": 16, "depth": 2, "num_heads": 2, "output_dim": 16, "num_future_tokens": 2},
)


@dataclass
class GeoAlignConfig(PresetConfig):
    """The GeoAlign policy (paper Table "Training and deployment configuration")."""

    # Variant (see module docstring).
    variant: str = "geoalign"
    # Observation / action interface; checked against an environment by check_env().
    camera_names: tuple[str, ...] = ("cam_high", "cam_right_wrist")
    image_size: tuple[int, int] = (112, 112)  # (H, W) of each camera image
    # Cameras rendered zoomed in, {name: factor} (the env's MujocoConfig.camera_zoom, from the
    # demonstrations); evaluation builds the env with the same zoom.
    camera_zoom: dict[str, float] = field(default_factory=dict)
    state_dim: int = 14
    action_dim: int = 14
    state_layout: tuple[str, ...] | None = None  # one name per state dim; checked when set
    # The state holds the task objects' poses too (privileged; ALOHA's `oracle` observation): the
    # learning ladder's first rung. Evaluation builds the env with `oracle=True` for such a policy.
    oracle_state: bool = False
    # With oracle_state: the state ends with each arm's TCP position too (ALOHA's `oracle_tcp`), which
    # evaluation's env is then built with.
    oracle_tcp: bool = False
    # The object-pose readout (0: none): a small head predicts this many privileged pose entries (the
    # objects' oracle poses, the last entries of a store collected with `--oracle`) from the semantic
    # tokens; training regresses them and the action head reads the prediction beside the state, as the
    # oracle policy reads the true poses (models/object_pose_readout.py). The policy's state stays
    # state_dim (its env gives no privileged entry); the store's is state_dim + object_pose_dim.
    object_pose_dim: int = 0
    # What the readout reads: "tokens", the semantic tokens pooled by learned queries
    # (models/object_pose_readout.py); or "keypoints", spatial-softmax keypoints of the camera images
    # on the readout's own small conv trunk (models/keypoint_pose_readout.py), positions finer than a
    # token's 16-pixel patch (the token readout placed the cube 2-2.5 cm off at the start of held-out
    # episodes, benchmarks/LADDER.md rung 2).
    pose_readout: str = "tokens"
    # With pose_readout="keypoints": the readout's MLP also reads each keypoint as a ray in the world frame
    # (its camera's centre and the unit direction through the keypoint, from the view's intrinsics and
    # extrinsics, which the env serves per frame: a fixed camera's calibration, a wrist camera's from the
    # arm's kinematics). For a fixed camera the ray is a fixed function of the keypoint, so it adds nothing
    # the MLP could not learn; for the wrist camera, whose pose changes every step, it is what makes its
    # keypoints say where a thing is in the world (a lifted block was read 3 cm low, near where it lay on
    # the table, when the readout had only cam_high's pixels and the wrist's: benchmarks/LADDER.md rung 3).
    pose_keypoint_rays: bool = False
    # Training only, with the readout: the share of training samples whose action head reads the
    # demonstration's true poses (normalized, plus N(0, pose_teacher_noise^2) in those units) instead of
    # the readout's prediction (teacher forcing). With 0 the head only ever sees predictions, which are
    # poor early in training, and it learned to lean on its images and state instead: on validation
    # seeds the 12k readout policy scored the same fed its predictions as fed the true poses (5/20 each,
    # benchmarks/readout_closed_loop.py, benchmarks/LADDER.md rung 2); trained with 0.5 and noise 0.2 the
    # head fed the true poses scored 13/20. The noise keeps the head tolerant of the readout's
    # closed-loop error (2-4 cm early in those rollouts).
    pose_teacher_prob: float = 0.0
    pose_teacher_noise: float = 0.0
    # Whether the action head's context holds image tokens. False (with a keypoint readout, rgb_only):
    # the head reads only the instruction, the joint state and the readout's poses, and the images reach
    # it only through the readout: perception, then control (train it with pose_teacher_prob=1, on the
    # true poses, as the rung-1 oracle controller was). On transfer_cube the same keypoint readout scored
    # 6/20 validation episodes beside its own image-reading head, and 20/20 (45/50 on test seeds) feeding
    # the oracle controller; as one policy with this head, 17/20 (benchmarks/LADDER.md rung 2).
    head_reads_images: bool = True
    horizon: int = 16  # action chunk length H
    replan_every: int = 8  # actions executed from a chunk before replanning (not given in the paper)
    # Where the flow sampler starts at evaluation (deterministic exploration): "gaussian", the paper's
    # N(0, I), drawn from the episode seed and the state so an episode is a function of its seed;
    # "zeros", the flow's origin (this project's convention before; both are reported with the results);
    # or "episode", one N(0, I) draw per episode seed used by every chunk of the episode, so that where
    # the demonstrations are multimodal (plate_top's wrist turns +-90 degrees near a 45-degree block
    # yaw) the chunks of one episode sample the same mode instead of a fresh one each query. Measured
    # worse there: 30% against 50% with zeros (benchmarks/LADDER.md, plate_top s4, validation seeds).
    initial_noise: str = "gaussian"
    # ACT's temporal ensembling (None: off): query every step and average the overlapping chunks'
    # predictions for it, the chunk made at step s weighing exp(-ensemble_decay * s) (ACT: 0.01).
    ensemble_decay: float | None = None
    # Shared width of the decoder context C = [Z_vlm; Z_geo].
    d_v: int = 64
    # GEP weights: the post-trained file, and DA-V2 as released (the no_post_training variant).
    # None = random initialization (tests and smoke runs).
    gep_checkpoint: str | None = None
    gep_base_checkpoint: str | None = None
    # (No optimizer settings: TrainConfig owns the learning rates and the weight decay.)
    # Components.
    gep: GEPConfig = field(default_factory=lambda: GEPConfig.from_preset("cpu"))
    aligner: AlignerConfig = field(default_factory=lambda: AlignerConfig.from_preset("cpu"))
    semantic: SemanticConfig = field(default_factory=lambda: SemanticConfig.from_preset("cpu"))
    head: FlowHeadConfig = field(default_factory=lambda: FlowHeadConfig.from_preset("cpu"))
    processor: ProcessorConfig = field(default_factory=lambda: ProcessorConfig.from_preset("cpu"))

    PRESETS: ClassVar[dict] = {
        # Paper Table "Training and deployment configuration": 3 views (cam_high and both wrists),
        # 14-D ALOHA state, horizon 16, d_v = 2,048 (geometry tokens projected to 2,048, Appendix
        # "GEP feature branch details"), LR 1e-4, AdamW weight decay 1e-5. ALOHA cameras are 480x640;
        # the GEP branch resizes to 518 and the semantic encoder to 224.
        "paper": {
            "camera_names": ("cam_high", "cam_left_wrist", "cam_right_wrist"),
            "image_size": (480, 640),
            "d_v": 2048,
        },
        # CPU: 2 views at 112x112 (GEP grid 16x16 per view), small widths, 4 DiT blocks.
        "cpu": {"camera_names": ("cam_high", "cam_right_wrist"), "image_size": (112, 112), "d_v": 64},
        # Tests, examples and smoke runs: the cpu components shrunk (TINY_COMPONENTS) behind a toy interface
        # (2 views at 28x28, 5-D state, 3-D actions of which 0 and 1 relative, H = 4).
        "tiny": {"camera_names": ("cam_a", "cam_b"), "image_size": (28, 28), "state_dim": 5, "action_dim": 3,
                 "horizon": 4, "replan_every": 2, **TINY_COMPONENTS, "processor": {"relative_action_dims": (0, 1)}},
    }
    # The component presets each policy preset starts from (the components have no tiny preset).
    COMPONENT_PRESETS: ClassVar[dict[str, str]] = {"paper": "paper", "cpu": "cpu", "tiny": "cpu"}
    # Fields that older configs held, with where their value lives now: from_dict drops them. They were
    # optimizer defaults that `geoalign train` never used (it set every parameter group from its
    # TrainConfig), so a saved policy's weights and behaviour do not depend on them.
    RETIRED_FIELDS: ClassVar[dict[str, str]] = {
        "lr": "TrainConfig.lr",
        "weight_decay": "TrainConfig.weight_decay",
        "gep_lr": "TrainConfig.lr * TrainConfig.encoder_lr_scale",
    }

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> "GeoAlignConfig":
        if name not in cls.PRESETS:
            raise ConfigError(f"{cls.__name__} has no preset {name!r}: expected one of {sorted(cls.PRESETS)}")
        values = dict(cls.PRESETS[name])
        for fname, ctype in _COMPONENTS.items():
            given = overrides.pop(fname, None)
            if isinstance(given, ctype):
                values[fname] = given
            else:
                values[fname] = ctype.from_preset(cls.COMPONENT_PRESETS[name], **{**values.pop(fname, {}), **(given or {})})
        values.update(overrides)
        return cls.from_dict(values)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "GeoAlignConfig":
        """:meth:`PresetConfig.from_dict`, dropping the :attr:`RETIRED_FIELDS` of configs saved before."""
        return super().from_dict(cls.without_retired(values))

    # Fields added since runs were first saved, with the value that is what older code did (no zoom):
    # a run.json saved before a field existed resumes with it (see upgraded()).
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {"camera_zoom": {}, "object_pose_dim": 0, "pose_teacher_prob": 0.0,
                                              "pose_teacher_noise": 0.0, "pose_readout": "tokens",
                                              "head_reads_images": True, "oracle_tcp": False,
                                              "pose_keypoint_rays": False}

    @classmethod
    def upgraded(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """``values`` (a :meth:`to_dict`, possibly of an older version) without the :attr:`RETIRED_FIELDS`
        and with the :attr:`ADDED_FIELDS` it lacks, so a run saved by older code compares equal.

        Example:
            >>> GeoAlignConfig.upgraded({"horizon": 16, "lr": 1e-4})
            {'horizon': 16, 'camera_zoom': {}, 'object_pose_dim': 0, 'pose_teacher_prob': 0.0, 'pose_teacher_noise': 0.0, 'pose_readout': 'tokens', 'head_reads_images': True, 'oracle_tcp': False, 'pose_keypoint_rays': False}
        """
        return {**cls.without_retired(values), **{k: v for k, v in cls.ADDED_FIELDS.items() if k not in values}}

    @classmethod
    def without_retired(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """``values`` (a :meth:`to_dict`, possibly of an older version) without the :attr:`RETIRED_FIELDS`.

        Example:
            >>> GeoAlignConfig.without_retired({"horizon": 16, "lr": 1e-4, "gep_lr": 5e-6})
            {'horizon': 16}
        """
        return {k: v for k, v in values.items() if k not in cls.RETIRED_FIELDS}

    @classmethod
    def for_env(cls, env: Any, preset: str = "cpu", variant: str = "geoalign", **overrides: Any) -> "GeoAlignConfig":
        """The ``preset``'s config of ``variant`` fitted to ``env``'s observations and actions.

        From ``env`` come the cameras (all of them; ``camera_names=`` picks a subset, ``()`` for a
        state-only policy), the image size, the state layout and its dim, the action dim, one GEP view
        per camera, ``oracle_state`` (``env.config.oracle``, ALOHA's privileged state) and the action
        representation: action dims named like a state entry in ``env.action_layout`` (absolute joint
        targets: ALOHA's arms, ManiSkill's ``pd_joint_pos`` arm) are predicted relative to it, grippers
        and delta actions as they are (:func:`~geoalign_rl.policy.processor.relative_dims_for_layouts`;
        an env without ``action_layout``: every dim as it is). ``overrides`` win over all of it; a
        component dict is merged. A ManiSkill policy is one line too (``gym.make`` takes seconds, so it
        is not run here): ``GeoAlignConfig.for_env(ManiSkillEnv("PushCube-v1", cameras=("base_camera",),
        control_mode="pd_joint_pos"))`` predicts the 7 arm joints relative to the state and the gripper
        as it is; with ``pd_ee_delta_pose`` every dim as it is.

        Example:
            >>> from geoalign_rl.envs.aloha import AlohaConfig, AlohaEnv
            >>> from geoalign_rl.tasks.aloha.transfer_cube import TransferCube
            >>> env = AlohaEnv(TransferCube(), AlohaConfig(cameras=(), max_episode_steps=2))  # state only
            >>> cfg = GeoAlignConfig.for_env(env, "tiny", variant="rgb_only")
            >>> cfg.camera_names, cfg.state_dim, cfg.action_dim, cfg.processor.relative_action_dims
            ((), 14, 14, (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12))
            >>> cfg.check_env(env)  # a policy built from it runs on env
            >>> env.close()
        """
        missing = [attr for attr in ENV_INTERFACE if not hasattr(env, attr)]
        if missing:
            raise ConfigError(f"environment {type(env).__name__} has no attribute(s) {missing}: expected "
                              f"{ENV_INTERFACE} (and optionally action_layout)")
        cameras = tuple(overrides.pop("camera_names", env.camera_names))
        unknown = [c for c in cameras if c not in tuple(env.camera_names)]
        if unknown:
            raise ConfigError(f"camera_names={cameras!r} is invalid: cameras {unknown} are not served by "
                              f"{type(env).__name__}, which has {tuple(env.camera_names)}")
        layout = tuple(env.state_layout)
        action_layout = getattr(env, "action_layout", None)
        relative = ({"relative_action_dims": ()} if action_layout is None
                    else relative_dims_for_layouts(layout, tuple(action_layout)))
        zoom = getattr(env, "camera_zoom", {})
        values: dict[str, Any] = dict(
            camera_names=cameras,
            image_size=tuple(env.image_size),
            camera_zoom={c: zoom[c] for c in cameras if c in zoom},
            state_dim=len(layout),
            state_layout=layout,
            action_dim=int(env.action_dim),
            oracle_state=bool(getattr(getattr(env, "config", None), "oracle", False)),
            oracle_tcp=bool(getattr(getattr(env, "config", None), "oracle_tcp", False)),
            gep={"num_views": max(1, len(cameras))},  # unused without a camera
            processor=relative,
        )
        given = overrides.get("processor")
        if isinstance(given, Mapping) and "relative_action_dims" in given:
            values["processor"] = {}  # the given action representation replaces the env's
        for name, value in overrides.items():
            if isinstance(value, Mapping) and isinstance(values.get(name), dict) and name != "camera_zoom":
                values[name] = {**values[name], **value}
            else:
                values[name] = value
        return cls.from_preset(preset, variant=variant, **values)

    def __post_init__(self):
        self.camera_names = tuple(self.camera_names)
        self.image_size = tuple(self.image_size)
        check(isinstance(self.camera_zoom, Mapping) and all(
            isinstance(z, (int, float)) and not isinstance(z, bool) and math.isfinite(z) and z > 0
            for z in self.camera_zoom.values()), "camera_zoom", self.camera_zoom,
            "a mapping of camera name to a finite positive zoom factor, e.g. {'cam_high': 2.0}")
        self.camera_zoom = {str(c): float(z) for c, z in self.camera_zoom.items()}
        if self.state_layout is not None:
            self.state_layout = tuple(self.state_layout)
        check(self.variant in VARIANTS, "variant", self.variant, f"one of {VARIANTS}")
        check(len(set(self.camera_names)) == len(self.camera_names), "camera_names", self.camera_names,
              "distinct camera names")
        check(len(self.camera_names) >= 1 or self.variant == "rgb_only", "camera_names", self.camera_names,
              f"at least one camera for variant {self.variant!r} (only 'rgb_only' runs state-only, without images)")
        check(len(self.image_size) == 2 and all(int(s) > 0 for s in self.image_size), "image_size",
              self.image_size, "(H, W) with positive sides")
        check(set(self.camera_zoom) <= set(self.camera_names), "camera_zoom", self.camera_zoom,
              f"zoom factors of cameras in camera_names {self.camera_names}")
        check(self.state_dim >= 1, "state_dim", self.state_dim, "at least 1")
        check(self.action_dim >= 1, "action_dim", self.action_dim, "at least 1")
        if self.state_layout is not None:
            check(len(self.state_layout) == self.state_dim, "state_layout", self.state_layout,
                  f"one name per state dim ({self.state_dim})")
        check(isinstance(self.object_pose_dim, int) and self.object_pose_dim >= 0, "object_pose_dim",
              self.object_pose_dim, "a number of pose entries >= 0 (0: no object-pose readout)")
        check(not self.oracle_tcp or self.oracle_state, "oracle_tcp", self.oracle_tcp,
              "False without oracle_state=True (the TCP entries extend the oracle state)")
        check(not (self.object_pose_dim and self.oracle_state), "object_pose_dim", self.object_pose_dim,
              "0 for a policy with oracle_state=True (it reads the true poses; the readout predicts them from images)")
        check(not (self.object_pose_dim and self.head.state_dropout > 0), "object_pose_dim", self.object_pose_dim,
              f"0 with head.state_dropout={self.head.state_dropout} (the dropout replaces the head's whole state "
              "token, the predicted poses with it; use one of the two)")
        check(not self.object_pose_dim or len(self.camera_names) >= 1, "object_pose_dim", self.object_pose_dim,
              "0 for a policy without cameras (the readout reads the poses off the images)")
        real = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
        check(self.pose_readout in POSE_READOUTS, "pose_readout", self.pose_readout, f"one of {POSE_READOUTS}")
        check(self.pose_readout == "tokens" or self.object_pose_dim, "pose_readout", self.pose_readout,
              "'tokens' (the default) for a policy without an object-pose readout (object_pose_dim=0)")
        check(isinstance(self.pose_keypoint_rays, bool), "pose_keypoint_rays", self.pose_keypoint_rays, "True or False")
        check(not self.pose_keypoint_rays or self.pose_readout == "keypoints", "pose_keypoint_rays",
              self.pose_keypoint_rays, f"False with pose_readout={self.pose_readout!r} (world rays are a keypoint "
              "readout's: pose_readout='keypoints')")
        check(real(self.pose_teacher_prob) and 0 <= self.pose_teacher_prob <= 1,
              "pose_teacher_prob", self.pose_teacher_prob, "a probability in [0, 1]")
        check(real(self.pose_teacher_noise) and self.pose_teacher_noise >= 0,
              "pose_teacher_noise", self.pose_teacher_noise, "a finite standard deviation >= 0 (normalized pose units)")
        check(not (self.pose_teacher_prob and not self.object_pose_dim), "pose_teacher_prob",
              self.pose_teacher_prob, "0 for a policy without an object-pose readout")
        check(not (self.pose_teacher_noise and not self.pose_teacher_prob), "pose_teacher_noise",
              self.pose_teacher_noise, "0 when pose_teacher_prob is 0 (the noise is added to the taught poses only)")
        check(isinstance(self.head_reads_images, bool), "head_reads_images", self.head_reads_images, "True or False")
        check(self.head_reads_images or (self.pose_readout == "keypoints" and not self.uses_geometry()),
              "head_reads_images", self.head_reads_images, "True unless the policy has a keypoint object-pose readout "
              "(object_pose_dim > 0, pose_readout='keypoints') and the rgb_only variant: without images the head "
              "sees the scene only through that readout")
        check(self.horizon >= 1, "horizon", self.horizon, "at least 1")
        check(1 <= self.replan_every <= self.horizon, "replan_every", self.replan_every,
              f"an integer in [1, horizon={self.horizon}]")
        check(self.initial_noise in INITIAL_NOISE, "initial_noise", self.initial_noise, f"one of {INITIAL_NOISE}")
        check(self.ensemble_decay is None or (isinstance(self.ensemble_decay, numbers.Real)
                                              and math.isfinite(self.ensemble_decay)), "ensemble_decay",
              self.ensemble_decay, "None (execute chunks) or a finite decay (> 0: older chunks weigh more, ACT's; "
              "< 0: newer ones)")
        check(self.d_v >= 1, "d_v", self.d_v, "a positive width")
        check(not self.uses_geometry() or self.gep.num_views == len(self.camera_names), "gep.num_views", self.gep.num_views,
              f"the number of cameras, {len(self.camera_names)} ({self.camera_names})")
        check(self.gep.checkpoint is None, "gep.checkpoint", self.gep.checkpoint,
              "None: set GeoAlignConfig.gep_checkpoint (post-trained) / gep_base_checkpoint (before "
              "post-training) instead; the variant picks one")
        check(self.gep.frozen, "gep.frozen", self.gep.frozen, "True: the unfrozen_encoder variant unfreezes the GEP")

    # -- variants ------------------------------------------------------------------------------
    def uses_geometry(self, variant: str | None = None) -> bool:
        """False for ``rgb_only``, the variant without a geometry branch."""
        return (variant or self.variant) != "rgb_only"

    def query_source(self, variant: str | None = None) -> str:
        """The aligner's query source for ``variant`` (``state``, ``learned`` or ``pooled``)."""
        v = variant or self.variant
        if v not in QUERY_SOURCE:
            raise ConfigError(f"variant {v!r} has no geometry aligner")
        return QUERY_SOURCE[v]

    def resolved_gep(self, variant: str | None = None) -> GEPConfig:
        """The GEP config of ``variant``: which checkpoint it loads and whether it is frozen."""
        v = variant or self.variant
        if v == "no_post_training":
            if self.gep_base_checkpoint is None and self.gep_checkpoint is not None:
                raise ConfigError(
                    "GeoAlignConfig.gep_base_checkpoint=None is invalid for variant 'no_post_training': "
                    "expected the DA-V2 weights before post-training (gep_checkpoint is set, so the "
                    "variant would otherwise differ from geoalign only by random weights)"
                )
            ckpt = self.gep_base_checkpoint
        else:
            ckpt = self.gep_checkpoint
        return dataclasses.replace(self.gep, checkpoint=ckpt, frozen=(v != "unfrozen_encoder"))

    # -- environment ---------------------------------------------------------------------------
    def observation_keys(self) -> list:
        """What this policy reads of a store's frames or an env's observation: each camera's image, the state,
        and each camera's intrinsic and extrinsic when its readout reads world rays (``pose_keypoint_rays``).

        Example:
            >>> from geoalign_rl import keys
            >>> GeoAlignConfig.from_preset("cpu").observation_keys() == [keys.image_key("cam_high"),
            ...                                                        keys.image_key("cam_right_wrist"), keys.STATE]
            True
        """
        from geoalign_rl import keys

        out = [keys.image_key(c) for c in self.camera_names] + [keys.STATE]
        if self.pose_keypoint_rays:
            out += [k(c) for c in self.camera_names for k in (keys.intrinsic_key, keys.extrinsic_key)]
        return out

    def env_options(self) -> dict[str, Any]:
        """The ``make_env`` options that give this policy its observations: its cameras, image size and
        zoom, and the oracle state if it reads it.

        Example:
            >>> GeoAlignConfig.from_preset("cpu", camera_zoom={"cam_high": 2}).env_options()
            {'cameras': ('cam_high', 'cam_right_wrist'), 'image_size': (112, 112), 'camera_zoom': {'cam_high': 2.0}}
        """
        options: dict[str, Any] = {"cameras": tuple(self.camera_names), "image_size": tuple(self.image_size)}
        if self.camera_zoom:
            options["camera_zoom"] = dict(self.camera_zoom)
        if self.oracle_state:
            options["oracle"] = True
        if self.oracle_tcp:
            options["oracle_tcp"] = True
        return options

    def check_env(self, env: Any) -> None:
        """Raises :class:`ConfigError` naming both sides when ``env`` does not match this config.

        ``env`` exposes ``camera_names``, ``image_size`` ``(H, W)``, ``state_layout`` (one name per
        state dim) and ``action_dim``.
        """
        for attr in ENV_INTERFACE:
            if not hasattr(env, attr):
                raise ConfigError(f"environment {type(env).__name__} has no attribute {attr!r}: "
                                  "expected camera_names, image_size, state_layout and action_dim")
        problems = []
        if tuple(env.camera_names) != self.camera_names:
            problems.append(f"cameras: env {tuple(env.camera_names)} vs config.camera_names {self.camera_names}")
        if tuple(env.image_size) != self.image_size:
            problems.append(f"image size: env {tuple(env.image_size)} vs config.image_size {self.image_size}")
        zoom = dict(getattr(env, "camera_zoom", {}))
        if zoom != self.camera_zoom:
            problems.append(f"camera zoom: env {zoom} vs config.camera_zoom {self.camera_zoom}")
        layout = tuple(env.state_layout)
        if len(layout) != self.state_dim:
            problems.append(f"state dim: env {len(layout)} ({layout}) vs config.state_dim {self.state_dim}")
        elif self.state_layout is not None and layout != self.state_layout:
            problems.append(f"state layout: env {layout} vs config.state_layout {self.state_layout}")
        if int(env.action_dim) != self.action_dim:
            problems.append(f"action dim: env {int(env.action_dim)} vs config.action_dim {self.action_dim}")
        if problems:
            raise ConfigError(f"environment {type(env).__name__} does not match GeoAlignConfig: " + "; ".join(problems))
