"""Procedural ambiguous scenes with exact ground truth (the true posterior modes of every view)."""

from __future__ import annotations

import dataclasses
import typing

from .._common import checked_number
from ..errors import SequenceError
from .ceiling import CeilingConfig, CeilingScene
from .colors import ColorsConfig, ColorsScene
from .common import ConfigFieldError, Nuisances, SceneSequence
from .trajectory import TrajectoryConfig

SCENES = {"ceiling": (CeilingScene, CeilingConfig), "colors": (ColorsScene, ColorsConfig)}


def _field_value(scene: str, field: str, kind, value):
    """``value`` for a config field annotated ``kind`` (an int is fine for a float field)."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigFieldError(scene, field, f"expected true or false, got {value!r}")
        return value
    if kind in (int, float):
        try:
            return checked_number(value, kind)
        except ValueError as exc:
            raise ConfigFieldError(scene, field, str(exc)) from None
    return value


def check_overrides(name: str, overrides: dict) -> dict:
    """``overrides`` of scene ``name``'s config, each checked against its field's type (ConfigFieldError
    naming the field otherwise) and converted to it; the scene itself checks the ranges."""
    if name not in SCENES:
        raise SequenceError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    _, cfg_cls = SCENES[name]
    hints = typing.get_type_hints(cfg_cls)
    fields = [f.name for f in dataclasses.fields(cfg_cls)]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ConfigFieldError(name, ", ".join(unknown), f"unknown config field(s); known: {', '.join(fields)}")
    return {k: _field_value(name, k, hints[k], v) for k, v in overrides.items()}


def make_scene(name: str, layout_seed: int = 0, **overrides):
    """Build a scene by name; ``overrides`` set fields of its config dataclass."""
    checked = check_overrides(name, {"layout_seed": layout_seed, **overrides})
    cls, cfg_cls = SCENES[name]
    return cls(cfg_cls(**checked))


__all__ = ["make_scene", "check_overrides", "ConfigFieldError", "CeilingScene", "CeilingConfig", "ColorsScene",
           "ColorsConfig", "Nuisances", "SceneSequence", "TrajectoryConfig", "SCENES"]
