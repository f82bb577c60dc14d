"""The config convention: one commented dataclass per component, with named presets.

Every component of the project (the GEP branch, the aligner, the flow head, an environment, a
training run) has one ``@dataclass`` config that subclasses :class:`PresetConfig`:

* fields are grouped by comment and documented where they are declared;
* named presets live in a class-level ``PRESETS`` dict mapping a name (at least ``"paper"`` and
  ``"cpu"``) to a dict of field overrides, with the paper table each value comes from in a comment;
* ``__post_init__`` validates and echoes the offending value through :func:`check`.

Example:
    >>> from dataclasses import dataclass
    >>> from typing import ClassVar
    >>> @dataclass
    ... class ToyConfig(PresetConfig):
    ...     # Model size.
    ...     width: int = 64  # hidden width
    ...     depth: int = 2  # number of blocks
    ...     PRESETS: ClassVar[dict] = {"paper": {"width": 2048, "depth": 32}, "cpu": {}}
    ...     def __post_init__(self):
    ...         check(self.width > 0, "width", self.width, "a positive integer")
    >>> ToyConfig.from_preset("paper").width
    2048
    >>> ToyConfig.from_preset("cpu", depth=3).depth
    3
    >>> ToyConfig(width=0)
    Traceback (most recent call last):
    ...
    geoalign_rl.config.ConfigError: ToyConfig.width=0 is invalid: expected a positive integer
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, ClassVar, TypeVar

__all__ = ["PresetConfig", "check", "ConfigError", "CheckpointMismatchError"]

C = TypeVar("C", bound="PresetConfig")


class ConfigError(ValueError):
    """A config value is invalid, or a config does not match what it is used with."""


class CheckpointMismatchError(ConfigError):
    """The weights in a checkpoint do not match the model they are loaded into (keys, shapes or config)."""


def check(condition: bool, field: str, value: Any, expected: str, owner: str | None = None) -> None:
    """Raises :class:`ConfigError` naming ``field``, the bad ``value`` and what was ``expected``.

    When called from ``__post_init__`` the owning class name is found from the caller's ``self``.
    """
    if condition:
        return
    if owner is None:
        import inspect

        frame = inspect.currentframe()
        caller = frame.f_back if frame is not None else None
        self_obj = caller.f_locals.get("self") if caller is not None else None
        owner = type(self_obj).__name__ if self_obj is not None else ""
    prefix = f"{owner}.{field}" if owner else field
    raise ConfigError(f"{prefix}={value!r} is invalid: expected {expected}")


class PresetConfig:
    """Mixin for config dataclasses: named presets, overrides, and a JSON round trip."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}

    @classmethod
    def preset_names(cls) -> list[str]:
        """The names accepted by :meth:`from_preset`."""
        return list(cls.PRESETS)

    @classmethod
    def from_preset(cls: type[C], name: str, **overrides: Any) -> C:
        """Builds the config of preset ``name``, then applies ``overrides`` (validated as usual)."""
        if name not in cls.PRESETS:
            raise ConfigError(
                f"{cls.__name__} has no preset {name!r}: expected one of {sorted(cls.PRESETS)}"
            )
        values = dict(cls.PRESETS[name])
        values.update(overrides)
        return cls.from_dict(values)

    def replace(self: C, **changes: Any) -> C:
        """A copy with ``changes`` applied and validated again."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable dict (nested configs become dicts, tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self), default=list))  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls: type[C], values: dict[str, Any]) -> C:
        """Builds a config from :meth:`to_dict` output; unknown keys are an error naming them."""
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ConfigError(
                f"{cls.__name__} got unknown field(s) {unknown}: expected some of {sorted(fields)}"
            )
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for name, value in values.items():
            kwargs[name] = _coerce(hints.get(name), value)
        return cls(**kwargs)  # type: ignore[call-arg]


def _coerce(hint: Any, value: Any) -> Any:
    """Turns JSON values back into the declared type: nested configs and tuples."""
    if value is None or hint is None:
        return value
    origin = typing.get_origin(hint)
    if origin is typing.Union or str(origin) == "types.UnionType":
        for arg in typing.get_args(hint):
            if arg is type(None):
                continue
            return _coerce(arg, value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(value, dict):
        if issubclass(hint, PresetConfig):
            return hint.from_dict(value)
        return hint(**value)
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(value)
    return value
