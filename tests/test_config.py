"""The config convention: presets, overrides, validation and JSON round trip."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from geoalign_rl.config import ConfigError, PresetConfig, check


@dataclass
class InnerConfig(PresetConfig):
    size: int = 4

    def __post_init__(self):
        check(self.size % 2 == 0, "size", self.size, "an even integer")


@dataclass
class OuterConfig(PresetConfig):
    cameras: tuple[str, ...] = ("a", "b")
    inner: InnerConfig = field(default_factory=InnerConfig)
    rate: float = 1e-4
    PRESETS: ClassVar[dict] = {"paper": {"cameras": ("a", "b", "c"), "rate": 1e-4}, "cpu": {"rate": 3e-4}}


def test_presets_and_overrides():
    assert OuterConfig.from_preset("paper").cameras == ("a", "b", "c")
    assert OuterConfig.from_preset("cpu", rate=1.0).rate == 1.0
    assert OuterConfig.preset_names() == ["paper", "cpu"]


def test_unknown_preset_names_the_choices():
    with pytest.raises(ConfigError, match=r"no preset 'gpu'.*\['cpu', 'paper'\]"):
        OuterConfig.from_preset("gpu")


def test_validation_echoes_value_and_owner():
    with pytest.raises(ConfigError, match=r"InnerConfig.size=3 is invalid: expected an even integer"):
        InnerConfig(size=3)
    with pytest.raises(ConfigError, match="InnerConfig.size=5"):
        InnerConfig().replace(size=5)


def test_round_trip_through_dict():
    cfg = OuterConfig(cameras=("x",), inner=InnerConfig(size=8))
    back = OuterConfig.from_dict(cfg.to_dict())
    assert back == cfg and isinstance(back.cameras, tuple) and isinstance(back.inner, InnerConfig)


def test_unknown_field_is_named():
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['colour'\]"):
        OuterConfig.from_dict({"colour": 1})
