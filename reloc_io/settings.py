"""How every setting of the project is declared, validated, loaded and reported: one pydantic model per config.

A setting is one field of a :class:`Settings` subclass, declared once, in one place: its type, its default, its
range (``Field(ge=, gt=, le=, lt=)``), its allowed values (``Literal[...]``) and a one-line
``Field(description=...)``. Validation is pydantic's (``model_validate`` for mappings read from YAML, JSON or a
checkpoint; ``model_dump`` for writing them), strict (an int field takes no 2.0 and no "2", a float field takes
an int, a text field takes no YAML boolean); unknown keys are errors. What an error says, what the example
settings file says of a field (``reloc config --example``) and what the CLI shows come from the same declaration.

Errors: a pydantic ValidationError never reaches a caller. :func:`settings_error` turns it into one line of the
config's own exception type (``settings_error`` of the class: FilterError here, InputError in reloc) that names
the config, the field path and what was expected against what came, e.g. ``FilterConfig.outlier_weight:
expected a number in (0, 1), got 1.5`` or ``cfg.yaml: train [val_gamma]: expected a fraction in (0, 1], got 2``.

Changes: ``updated(cfg, field=value, ...)`` is ``dataclasses.replace`` with validation (pydantic's
``model_copy`` does not validate); a mapping given for a nested config changes only the fields it names.

This module lives in reloc_io/, the bottom of the import graph, so that every layer declares its settings the same
way; it imports nothing of the project (pydantic only).
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import annotated_types
from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError


class Noun:
    """``Annotated`` metadata: what a field's value is called where the type's own word is too vague."""

    def __init__(self, words: str):
        self.words = words


Fraction = Annotated[float, Noun("a fraction")]  # a share of something, with its range in the Field

YAML_BOOLEAN_HINT = ("YAML reads an unquoted off, on, yes or no as a boolean: quote it, e.g. \"off\"")


class Settings(BaseModel):
    """A config: frozen, unknown keys refused, strict types. Subclasses set how their errors read:
    ``settings_error`` (the exception type), ``settings_where`` (the config's name where no file is involved) and
    ``settings_field`` (how a field is named within it, from ``{where}`` and the dotted ``{path}``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    settings_error: ClassVar[type[Exception]] = ValueError
    settings_where: ClassVar[str] = "settings"
    settings_field: ClassVar[str] = "{where} [{path}]"

    def __init__(self, /, **data: Any):
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise settings_error(type(self), exc) from None

    # pydantic calls a model's own __init__ to validate it where it is nested; this one only converts the error,
    # which must happen once, for the outermost config (it knows the whole path), so pydantic is told it is its own.
    __init__.__pydantic_base_init__ = True

    def __setattr__(self, name: str, value: Any) -> None:  # configs that are not frozen validate assignments
        try:
            super().__setattr__(name, value)
        except ValidationError as exc:
            if any(e["type"] == "frozen_instance" for e in exc.errors()):
                raise
            raise settings_error(type(self), exc) from None

    @classmethod
    def model_validate(cls, obj: Any, *, where: str | None = None, **kwargs: Any):
        """pydantic's ``model_validate``; ``where`` names the source in errors (e.g. ``cfg.yaml: train``)."""
        try:
            return super().model_validate(obj, **kwargs)
        except ValidationError as exc:
            raise settings_error(cls, exc, where) from None


S = TypeVar("S", bound=Settings)


def updated(cfg: S, /, **changes: Any) -> S:
    """``cfg`` with ``changes``, validated like a new config (``dataclasses.replace`` for settings)."""
    return overlay(cfg, changes)


def overlay(cfg: S, data: Any, where: str | None = None) -> S:
    """``cfg`` with the fields of the mapping ``data`` (read from a file: ``where`` names it in errors) set, field
    by field: a mapping for a nested config changes the fields it names and keeps the others."""
    if not isinstance(data, Mapping):
        raise cfg.settings_error(f"{where or cfg.settings_where}: expected a mapping, got {type(data).__name__}")
    return type(cfg).model_validate(_merged(cfg, data), where=where)


def _merged(cfg: Settings, data: Mapping) -> dict:
    out = dict(cfg)
    for key, value in data.items():
        current = out.get(key)
        out[key] = _merged(current, value) if isinstance(current, Settings) and isinstance(value, Mapping) else value
    return out


def default_of(cls: type[Settings], name: str) -> Any:
    """The declared default of field ``name`` (for a CLI flag that mirrors it)."""
    return cls.model_fields[name].get_default(call_default_factory=True)


def relation_error(field: str, expected: str, got: Any) -> PydanticCustomError:
    """The error a model validator raises when a field does not fit another one (``field``: the one to name)."""
    return PydanticCustomError("field_relation", "{field}: expected {expected}",
                               {"field": field, "expected": expected, "got": got})


# --- what a declaration says, in words ------------------------------------------------------------------------

def _optional(annotation) -> tuple[Any, bool]:
    """(the annotation without None, whether None is allowed)."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1 and len(args) < len(typing.get_args(annotation)):
            return args[0], True
    return annotation, False


def nested_settings(info: FieldInfo) -> type[Settings] | None:
    """The config class a field holds, if it holds one."""
    annotation, _ = _optional(info.annotation)
    return annotation if isinstance(annotation, type) and issubclass(annotation, Settings) else None


def choices(info: FieldInfo) -> tuple | None:
    """The allowed values of a ``Literal`` field, else None."""
    annotation, _ = _optional(info.annotation)
    return typing.get_args(annotation) if typing.get_origin(annotation) is Literal else None


def _bound(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def range_words(info: FieldInfo) -> str:
    """`` >= 1``, `` in (0, 1]``, `` in 1..10`` (an integer range), or "" for a field without bounds."""
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        if isinstance(m, annotated_types.Ge):
            lo, lo_open = m.ge, False
        elif isinstance(m, annotated_types.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, annotated_types.Le):
            hi, hi_open = m.le, False
        elif isinstance(m, annotated_types.Lt):
            hi, hi_open = m.lt, True
    if lo is not None and hi is not None:
        if _optional(info.annotation)[0] is int and not (lo_open or hi_open):
            return f" in {lo}..{hi}"
        return f" in {'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {_bound(lo)}"
    if hi is not None:
        return f" {'<' if hi_open else '<='} {_bound(hi)}"
    return ""


_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "text", dict: "a mapping"}


def expected_words(info: FieldInfo) -> str:
    """What a field takes, from its declaration: "a number in (0, 1)", "one of avg, flatten", "null or an integer
    >= 1", "a mapping of AugmentConfig fields"."""
    annotation, nullable = _optional(info.annotation)
    allowed = choices(info)
    nested = nested_settings(info)
    if allowed is not None:
        words = "one of " + ", ".join(str(v) for v in allowed)
    elif nested is not None:
        words = f"a mapping of {nested.__name__} fields"
    else:
        noun = next((m.words for m in info.metadata if isinstance(m, Noun)), None)
        words = (noun or _TYPE_WORDS.get(typing.get_origin(annotation) or annotation, str(annotation))) \
            + range_words(info)
    return f"null or {words}" if nullable else words


# --- ValidationError -> one line -----------------------------------------------------------------------------

def _field_at(cls: type[Settings], path: tuple[str, ...]) -> FieldInfo | None:
    info = None
    for name in path:
        if cls is None or name not in cls.model_fields:
            return None
        info = cls.model_fields[name]
        cls = nested_settings(info)
    return info


def _label(cls: type[Settings], where: str, path: tuple[str, ...]) -> str:
    return cls.settings_field.format(where=where, path=".".join(path)) if path else where


def settings_error(cls: type[Settings], exc: ValidationError, where: str | None = None) -> Exception:
    """The first problem of ``exc`` (a validation of ``cls``) as one line of ``cls.settings_error``: the config
    (``where``, else ``cls.settings_where``), the field path, what was expected and what came. Unknown keys of
    one mapping are reported together, with the known ones."""
    where = where or cls.settings_where
    errors = exc.errors(include_url=False)
    first = errors[0]
    loc = tuple(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        parent = loc[:-1]
        unknown = [str(e["loc"][-1]) for e in errors
                   if e["type"] == "extra_forbidden" and tuple(str(p) for p in e["loc"][:-1]) == parent]
        holder = nested_settings(_field_at(cls, parent)) if parent else cls
        known = f"; expected some of {', '.join(holder.model_fields)}" if holder is not None else ""
        return cls.settings_error(f"{_label(cls, where, parent)}: unknown key(s) {', '.join(unknown)}{known}")
    ctx = first.get("ctx") or {}
    if first["type"] == "field_relation":  # relation_error, raised by a model validator at ``loc``
        loc, expected, got = (*loc, ctx["field"]), ctx["expected"], ctx["got"]
    else:
        info = _field_at(cls, loc)
        got = first["input"]
        if info is not None:
            expected = expected_words(info)
        elif first["type"] in ("model_type", "model_attributes_type", "dict_type"):
            expected = "a mapping"
        else:
            expected = first["msg"][0].lower() + first["msg"][1:]
    message = f"{_label(cls, where, loc)}: expected {expected}, got {got!r}"
    if isinstance(got, bool) and (expected.startswith("one of") or expected.endswith("text")):
        message += f" ({YAML_BOOLEAN_HINT})"
    return cls.settings_error(message)
