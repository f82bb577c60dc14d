"""Semantic (RGB-language) tokens ``Z_vlm [B, L_v, d_v]`` for the action decoder.

In the paper, ``Z_vlm = E_vlm(I, l)`` comes from GR00T N1.6's Eagle-2B VLM, which cannot run on this
CPU. :class:`SemanticEncoder` is the interface any replacement implements:

* ``forward(images uint8 [B, V, 3, H, W], instruction_embedding [B, d_text])`` returns
  ``(tokens [B, L_v, d_v], mask [B, L_v] bool)``, ``mask`` True where a token is valid (the head's
  cross-attention ignores the rest, so a VLM with variable-length prompts can pad);
* the constructor takes ``(config, num_views, d_v)``; register a new class with
  :func:`register_semantic_encoder` and select it with ``SemanticConfig.kind``.

The default :class:`CompactSemanticEncoder` trains from scratch: each view is center-cropped to a
square and resized (the paper's VLM preprocessing: short side 256, crop 244, resize 224), then a
tokenizer shared across views (``stem="patch"``: a ViT patch embedding; ``stem="conv"``: a stack of
stride-2 3x3 convolutions, the convolutional stem of Xiao et al. 2021, "Early convolutions help
transformers see better", which learns from a few demonstrations where a patch embedding trained
from scratch does not), learned 2-D position and view embeddings, ``num_instruction_tokens`` tokens
projected from a frozen sentence embedding (see :mod:`geoalign_rl.models.instruction_encoder`), and
a few pre-norm transformer layers over the joint sequence.

Example:
    >>> import torch
    >>> cfg = SemanticConfig(image_size=28, patch_size=14, width_layers=1, num_heads=2,
    ...                      num_instruction_tokens=2, instruction_dim=16)
    >>> enc = build_semantic_encoder(cfg, num_views=2, d_v=8)
    >>> images = torch.randint(0, 256, (3, 2, 3, 28, 28), dtype=torch.uint8)
    >>> tokens, mask = enc(images, torch.randn(3, 16))
    >>> tokens.shape, mask.shape, bool(mask.all())  # 2 views x 2 x 2 patches + 2 instruction tokens
    (torch.Size([3, 10, 8]), torch.Size([3, 10]), True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from geoalign_rl.config import PresetConfig, check
from geoalign_rl.models.instruction_encoder import INSTRUCTION_BACKENDS

__all__ = [
    "SemanticConfig",
    "SemanticEncoder",
    "CompactSemanticEncoder",
    "register_semantic_encoder",
    "build_semantic_encoder",
    "SEMANTIC_ENCODERS",
    "STEMS",
    "conv_stem",
]

STEMS = ("patch", "conv")
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class SemanticConfig(PresetConfig):
    """The semantic encoder standing in for GR00T's Eagle VLM (paper Table "Training and deployment":
    images resized to 224x224 for the VLM)."""

    kind: str = "compact"  # a name registered in SEMANTIC_ENCODERS
    # Image tokenizer.
    image_size: int = 56  # square input of the tokenizer; views are resized to it
    patch_size: int = 14  # pixels per token side (the stem's total stride)
    stem: str = "patch"  # "patch" (one patch_size x patch_size convolution) or "conv" (log2(patch_size)
    #                      stride-2 3x3 convolutions with channel LayerNorm + GELU; patch_size a power of two)
    crop_fraction: float = 1.0  # central square crop, as a fraction of the short side, before resizing
    width_layers: int = 2  # pre-norm transformer layers over [image tokens; instruction tokens]
    num_heads: int = 4  # attention heads of those layers
    # Instruction.
    instruction_backend: str = "auto"  # "minilm" (real MiniLM), "hashing" (fallback) or "auto"
    instruction_dim: int = 384  # sentence-embedding width (MiniLM: 384)
    num_instruction_tokens: int = 4  # tokens projected from the sentence embedding

    PRESETS: ClassVar[dict] = {
        # 224x224 VLM input (paper Table "Training and deployment"); the Eagle-2B VLM itself is not
        # reproduced: a compact tokenizer at d_v = 2048 takes its place.
        # short side -> 256, center crop 244, resize 224: a central crop of 244/256 of the short side.
        "paper": {"image_size": 224, "patch_size": 14, "crop_fraction": 244 / 256, "width_layers": 2, "num_heads": 16},
        # CPU: the 112x112 camera image at full resolution through a convolutional stem, 7x7 tokens
        # per view. (A 14-pixel patch embedding of a 56x56 resize, the first cpu preset, did not
        # learn a single ALOHA pick-and-place from 10 demonstrations: benchmarks/RESULTS.md, "Check".)
        "cpu": {"image_size": 112, "patch_size": 16, "stem": "conv", "width_layers": 1, "num_heads": 4},
    }

    def __post_init__(self):
        check(self.kind in SEMANTIC_ENCODERS, "kind", self.kind, f"one of {sorted(SEMANTIC_ENCODERS)}")
        check(self.patch_size >= 1 and self.image_size % self.patch_size == 0, "image_size", self.image_size,
              f"a positive multiple of patch_size={self.patch_size}")
        check(self.stem in STEMS, "stem", self.stem, f"one of {STEMS}")
        if self.stem == "conv":
            check(self.patch_size >= 2 and self.patch_size & (self.patch_size - 1) == 0, "patch_size",
                  self.patch_size, "a power of two >= 2 for stem='conv' (one stride-2 convolution per halving)")
        check(0.0 < self.crop_fraction <= 1.0, "crop_fraction", self.crop_fraction, "a fraction in (0, 1]")
        check(self.width_layers >= 0, "width_layers", self.width_layers, ">= 0")
        check(self.num_heads >= 1, "num_heads", self.num_heads, "at least 1")
        check(self.instruction_backend in INSTRUCTION_BACKENDS, "instruction_backend", self.instruction_backend,
              f"one of {INSTRUCTION_BACKENDS}")
        check(self.instruction_dim >= 1, "instruction_dim", self.instruction_dim, "a positive width")
        check(self.num_instruction_tokens >= 1, "num_instruction_tokens", self.num_instruction_tokens, "at least 1")


class SemanticEncoder(nn.Module):
    """Interface: ``(images uint8 [B, V, 3, H, W], instruction_embedding [B, d_text]) -> (Z_vlm, mask)``.

    ``V`` may be 0 (a state-only policy): the tokens then come from the instruction alone.
    """

    d_v: int
    num_views: int

    def forward(self, images: torch.Tensor, instruction_embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class CompactSemanticEncoder(SemanticEncoder):
    """Patch tokens of every view plus instruction tokens, mixed by a small transformer."""

    # The tokenizer runs in channels_last (NHWC) memory: oneDNN's NHWC convolutions are faster on a CPU (the
    # cpu preset's conv stem, forward and backward: 1.2x with its norms, the first 3-channel layer 4x) and ChannelLayerNorm's
    # permutes become views instead of copies. The same math up to float round-off; False: NCHW.
    channels_last: bool = True

    def __init__(self, config: SemanticConfig, num_views: int, d_v: int):
        super().__init__()
        if d_v % config.num_heads:
            raise ValueError(f"d_v={d_v} is not divisible by SemanticConfig.num_heads={config.num_heads}")
        self.config = config
        self.d_v = d_v
        self.num_views = num_views
        n = config.image_size // config.patch_size
        if config.stem == "patch":
            self.patch_embed = nn.Conv2d(3, d_v, kernel_size=config.patch_size, stride=config.patch_size)
        else:
            self.patch_embed = conv_stem(d_v, num_halvings=config.patch_size.bit_length() - 1)
        self.pos_embed = nn.Parameter(torch.zeros(n * n, d_v))
        self.view_embed = nn.Parameter(torch.zeros(num_views, d_v))
        self.instruction_proj = nn.Linear(config.instruction_dim, config.num_instruction_tokens * d_v)
        self.instruction_pos = nn.Parameter(torch.zeros(config.num_instruction_tokens, d_v))
        layer = nn.TransformerEncoderLayer(
            d_v, config.num_heads, dim_feedforward=4 * d_v, dropout=0.0, activation="gelu",
            batch_first=True, norm_first=True,
        )
        self.layers = nn.TransformerEncoder(layer, config.width_layers, enable_nested_tensor=False) if config.width_layers else None
        self.norm = nn.LayerNorm(d_v)
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Small-normal learned embeddings."""
        for p in (self.pos_embed, self.view_embed, self.instruction_pos):
            nn.init.normal_(p, std=0.02)

    def forward(self, images: torch.Tensor, instruction_embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, V = images.shape[:2]
        if V != self.num_views:
            raise ValueError(f"got {V} views: the semantic encoder was built for {self.num_views}")
        if V == 0:  # a state-only policy: instruction tokens alone
            return self._mix(self._instruction_tokens(instruction_embedding, B))
        S = self.config.image_size
        x = images.flatten(0, 1).float() / 255.0  # [B*V, 3, H, W]
        H, W = x.shape[-2:]
        side = int(round(min(H, W) * self.config.crop_fraction))
        top, left = (H - side) // 2, (W - side) // 2
        x = x[..., top : top + side, left : left + side]  # [B*V, 3, side, side] central square
        if x.shape[-2:] != (S, S):
            x = F.interpolate(x, size=(S, S), mode="bilinear", align_corners=False, antialias=True)  # [B*V, 3, S, S]
        x = (x - self.mean) / self.std  # [B*V, 3, S, S]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)  # [B*V, 3, S, S] stored as [B*V, S, S, 3]
        x = self.patch_embed(x).flatten(2).transpose(1, 2)  # [B*V, n*n, d_v]
        x = x + self.pos_embed  # [B*V, n*n, d_v]
        x = x.view(B, V, -1, self.d_v) + self.view_embed[:, None]  # [B, V, n*n, d_v]
        x = x.flatten(1, 2)  # [B, V*n*n, d_v]
        t = self._instruction_tokens(instruction_embedding, B)  # [B, T, d_v]
        return self._mix(torch.cat([x, t], dim=1))  # [B, L_v, d_v], [B, L_v]

    def _instruction_tokens(self, instruction_embedding: torch.Tensor, B: int) -> torch.Tensor:
        """``[B, d_text] -> [B, T, d_v]``: the projected sentence embedding plus its positions."""
        return self.instruction_proj(instruction_embedding).view(B, -1, self.d_v) + self.instruction_pos

    def _mix(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The transformer layers and final norm over ``tokens [B, L_v, d_v]``; all tokens valid."""
        if self.layers is not None:
            tokens = self.layers(tokens)  # [B, L_v, d_v]
        tokens = self.norm(tokens)  # [B, L_v, d_v]
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)  # [B, L_v]
        return tokens, mask


class ChannelLayerNorm(nn.LayerNorm):
    """LayerNorm over the channels of ``[N, C, H, W]`` at every pixel (no copy for a channels_last input)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)  # [N, C, H, W]


def conv_stem(d_out: int, num_halvings: int, base_width: int = 32) -> nn.Sequential:
    """``num_halvings`` stride-2 3x3 convolutions ``[N, 3, S, S] -> [N, d_out, S / 2**k, S / 2**k]``.

    Widths double from ``base_width`` (capped at ``d_out``); every layer but the last is followed by
    a per-pixel LayerNorm over channels (ConvNeXt's; unlike GroupNorm it keeps each token a function
    of its receptive field only) and GELU, so the last is a plain linear map into the token width,
    like a patch embedding.

    Example:
        >>> import torch
        >>> conv_stem(64, num_halvings=3)(torch.zeros(2, 3, 32, 32)).shape
        torch.Size([2, 64, 4, 4])
    """
    layers: list[nn.Module] = []
    c_in = 3
    for i in range(num_halvings):
        last = i == num_halvings - 1
        c_out = d_out if last else min(base_width * 2**i, d_out)
        layers.append(nn.Conv2d(c_in, c_out, kernel_size=3, stride=2, padding=1))
        if not last:
            layers += [ChannelLayerNorm(c_out), nn.GELU()]
        c_in = c_out
    return nn.Sequential(*layers)


SEMANTIC_ENCODERS: dict[str, type[SemanticEncoder]] = {"compact": CompactSemanticEncoder}


def register_semantic_encoder(name: str, cls: type[SemanticEncoder]) -> None:
    """Makes ``cls`` selectable as ``SemanticConfig(kind=name)`` (e.g. a pretrained VLM on a GPU machine)."""
    if not (isinstance(cls, type) and issubclass(cls, SemanticEncoder)):
        raise TypeError(f"{cls!r} is not a SemanticEncoder subclass")
    SEMANTIC_ENCODERS[name] = cls


def build_semantic_encoder(config: SemanticConfig, num_views: int, d_v: int) -> SemanticEncoder:
    """The encoder of kind ``config.kind``."""
    return SEMANTIC_ENCODERS[config.kind](config, num_views, d_v)
