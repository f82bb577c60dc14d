"""``GeoAlignConfig``: the whole policy in one config, composing the component configs.

``GeoAlignConfig.from_preset(name)`` builds every component from its own preset of the same name
(``GEPConfig``, ``AlignerConfig``, ``SemanticConfig``, ``FlowHeadConfig``, ``ProcessorConfig``), then
applies the policy-level preset and the overrides. A component override can be a config instance
or a dict of field overrides merged into that component's preset.

The ``variant`` field selects one of the paper's controlled variants (Section "Experiments" and
Appendix "Baselines"): ``geoalign`` (full model), ``no_state_queries`` (learned query slots),
``no_spatial_query`` (global average pooling into static tokens), ``rgb_only`` (no geometry
branch), ``no_post_training`` (GEP weights as loaded before post-training: ``gep_base_checkpoint``)
and ``unfrozen_encoder`` (the GEP backbone trains, at ``gep_lr``).

Example:
    >>> cfg = GeoAlignConfig.from_preset("cpu")
    >>> cfg.camera_names, cfg.gep.num_views, cfg.horizon
    (('cam_high', 'cam_right_wrist'), 2, 16)
    >>> cfg.resolved_gep("no_post_training").checkpoint is None  # no base weights configured
    True
    >>> GeoAlignConfig.from_preset("paper").head.depth
    32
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
from dataclasses import dataclass, field
from typing import Any, ClassVar

from geoalign_rl.config import ConfigError, PresetConfig, check
from geoalign_rl.models.flow_matching_head import FlowHeadConfig
from geoalign_rl.models.gep_encoder import GEPConfig
from geoalign_rl.models.semantic_encoder import SemanticConfig
from geoalign_rl.models.state_query_aligner import AlignerConfig
from geoalign_rl.policy.processor import ProcessorConfig

__all__ = ["GeoAlignConfig", "VARIANTS"]

INITIAL_NOISE = ("gaussian", "zeros")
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


@dataclass
class GeoAlignConfig(PresetConfig):
    """The GeoAlign policy (paper Table "Training and deployment configuration")."""

    # Variant (see module docstring).
    variant: str = "geoalign"
    # Observation / action interface; checked against an environment by check_env().
    camera_names: tuple[str, ...] = ("cam_high", "cam_right_wrist")
    image_size: tuple[int, int] = (112, 112)  # (H, W) of each camera image
    state_dim: int = 14
    action_dim: int = 14
    state_layout: tuple[str, ...] | None = None  # one name per state dim; checked when set
    # The state holds the task objects' poses too (privileged; ALOHA's `oracle` observation): the
    # learning ladder's first rung. Evaluation builds the env with `oracle=True` for such a policy.
    oracle_state: bool = False
    horizon: int = 16  # action chunk length H
    replan_every: int = 8  # actions executed from a chunk before replanning (not given in the paper)
    # Where the flow sampler starts at evaluation (deterministic exploration): "gaussian", the paper's
    # N(0, I), drawn from the episode seed and the state so an episode is a function of its seed; or
    # "zeros", the flow's origin (this project's convention before; both are reported with the results).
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
    # Optimization defaults of actor.parameter_groups(); `geoalign train` takes lr, weight decay and
    # the encoder's lr ratio from its TrainConfig instead.
    lr: float = 1e-4
    weight_decay: float = 1e-5
    gep_lr: float = 5e-6  # GEP backbone learning rate in unfrozen_encoder (paper post-training encoder LR)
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
                values[fname] = ctype.from_preset(name, **values.pop(fname, {}), **(given or {}))
        values.update(overrides)
        return cls.from_dict(values)

    def __post_init__(self):
        self.camera_names = tuple(self.camera_names)
        self.image_size = tuple(self.image_size)
        if self.state_layout is not None:
            self.state_layout = tuple(self.state_layout)
        check(self.variant in VARIANTS, "variant", self.variant, f"one of {VARIANTS}")
        check(len(set(self.camera_names)) == len(self.camera_names), "camera_names", self.camera_names,
              "distinct camera names")
        check(len(self.camera_names) >= 1 or self.variant == "rgb_only", "camera_names", self.camera_names,
              f"at least one camera for variant {self.variant!r} (only 'rgb_only' runs state-only, without images)")
        check(len(self.image_size) == 2 and all(int(s) > 0 for s in self.image_size), "image_size",
              self.image_size, "(H, W) with positive sides")
        check(self.state_dim >= 1, "state_dim", self.state_dim, "at least 1")
        check(self.action_dim >= 1, "action_dim", self.action_dim, "at least 1")
        if self.state_layout is not None:
            check(len(self.state_layout) == self.state_dim, "state_layout", self.state_layout,
                  f"one name per state dim ({self.state_dim})")
        check(self.horizon >= 1, "horizon", self.horizon, "at least 1")
        check(1 <= self.replan_every <= self.horizon, "replan_every", self.replan_every,
              f"an integer in [1, horizon={self.horizon}]")
        check(self.initial_noise in INITIAL_NOISE, "initial_noise", self.initial_noise, f"one of {INITIAL_NOISE}")
        check(self.ensemble_decay is None or self.ensemble_decay >= 0, "ensemble_decay", self.ensemble_decay,
              "None (execute chunks) or a decay >= 0")
        check(self.d_v >= 1, "d_v", self.d_v, "a positive width")
        check(self.lr > 0 and self.gep_lr > 0, "lr/gep_lr", (self.lr, self.gep_lr), "positive learning rates")
        check(self.weight_decay >= 0, "weight_decay", self.weight_decay, ">= 0")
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
    def check_env(self, env: Any) -> None:
        """Raises :class:`ConfigError` naming both sides when ``env`` does not match this config.

        ``env`` exposes ``camera_names``, ``image_size`` ``(H, W)``, ``state_layout`` (one name per
        state dim) and ``action_dim``.
        """
        for attr in ("camera_names", "image_size", "state_layout", "action_dim"):
            if not hasattr(env, attr):
                raise ConfigError(f"environment {type(env).__name__} has no attribute {attr!r}: "
                                  "expected camera_names, image_size, state_layout and action_dim")
        problems = []
        if tuple(env.camera_names) != self.camera_names:
            problems.append(f"cameras: env {tuple(env.camera_names)} vs config.camera_names {self.camera_names}")
        if tuple(env.image_size) != self.image_size:
            problems.append(f"image size: env {tuple(env.image_size)} vs config.image_size {self.image_size}")
        layout = tuple(env.state_layout)
        if len(layout) != self.state_dim:
            problems.append(f"state dim: env {len(layout)} ({layout}) vs config.state_dim {self.state_dim}")
        elif self.state_layout is not None and layout != self.state_layout:
            problems.append(f"state layout: env {layout} vs config.state_layout {self.state_layout}")
        if int(env.action_dim) != self.action_dim:
            problems.append(f"action dim: env {int(env.action_dim)} vs config.action_dim {self.action_dim}")
        if problems:
            raise ConfigError(f"environment {type(env).__name__} does not match GeoAlignConfig: " + "; ".join(problems))
