"""Typed configurations (dataclasses) and ``key=value`` overrides from the command line."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError, UnknownNameError
from .limits import check_field


@dataclass(frozen=True)
class NoOptions:
    """The options of a plugin that takes none."""


class ConfiguredPlugin:
    """A plugin whose options are the dataclass ``Config`` (every kind: a method's ``-o``, a dataset's and a
    perturbation's ``-s`` / ``--perturb`` parameters). Datasets and perturbations once called it ``Params``; a
    plugin that still does is read the same way, and ``Params`` names the same class."""

    Config: typing.ClassVar[type] = NoOptions

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = vars(cls)
        if "Params" in own and "Config" not in own:
            cls.Config = own["Params"]
        cls.Params = cls.Config

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def parse_assignments(items: Iterable[str], flag: str) -> dict[str, str]:
    """Turn ``["a=1", "b=x"]`` into ``{"a": "1", "b": "x"}``; a malformed item, or a key given twice (which value
    was meant?), is a ConfigError."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{flag} expects key=value, got {item!r}")
        if key in out:
            raise ConfigError(f"{flag}: {key} is given twice ({key}={out[key]} and {key}={value.strip()}); give it "
                              f"once")
        out[key] = value.strip()
    return out


def _base_type(tp: Any) -> Any:
    """Strip Optional[...] / X | None down to X."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert a string (or JSON-ish value) to the declared type of a config field."""
    if isinstance(value, str) and value.lower() in ("none", "null") and type(None) in typing.get_args(tp):
        return None
    tp = _base_type(tp)
    origin = typing.get_origin(tp)
    try:
        if tp is bool:
            if isinstance(value, bool):
                return value
            text = str(value).lower()
            if text in _TRUE:
                return True
            if text in _FALSE:
                return False
            raise ValueError("expected true or false")
        if tp is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError("expected an integer")
            return check_field(int(value), key)
        if tp is float:
            if isinstance(value, bool):
                raise ValueError("expected a number")
            return check_field(float(value), key)
        if tp is str:
            return str(value)
        if typing.get_origin(tp) is typing.Literal:
            choices = typing.get_args(tp)
            if value not in choices:
                raise ValueError(f"expected one of {', '.join(map(str, choices))}")
            return value
        if origin in (tuple, list):
            items = json.loads(value) if isinstance(value, str) and value.startswith("[") else value
            if isinstance(items, str):
                items = [v for v in items.split(",") if v.strip()]
            args = typing.get_args(tp)
            inner = args[0] if args else str
            return origin(coerce(v, inner, key) for v in items)
    except (TypeError, ValueError, json.JSONDecodeError) as exc:
        raise ConfigError(f"bad value {value!r} for {key!r} ({_type_name(tp)}): {exc}") from None
    return value


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def build(cls: type, overrides: Mapping[str, Any] | None = None, what: str = "option") -> Any:
    """Instantiate the dataclass ``cls`` with typed overrides; unknown keys suggest the close ones."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in (overrides or {}).items():
        if key not in fields:
            raise UnknownNameError(what, key, fields)
        kwargs[key] = coerce(value, hints[key], key)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid {what}s: {exc}") from None


def as_dict(config: Any) -> dict[str, Any]:
    """A JSON-able dict of a dataclass config (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def describe(cls: type) -> dict[str, Any]:
    """Field name -> default value, for ``regbench list``."""
    return as_dict(cls())
