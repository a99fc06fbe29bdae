"""Typed configs: frozen dataclasses written as JSON beside every dataset, checkpoint and report.

``config_to_dict`` and ``config_from_dict`` round-trip nested dataclasses, tuples and the basic
types, so that a result can always be reproduced from the folder it sits in.
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from posevox._io import atomic_write_json
from posevox.errors import ConfigError

__all__ = ["config_from_dict", "config_to_dict", "load_config", "save_config"]

C = TypeVar("C")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Return a JSON-ready dict of a dataclass instance (tuples become lists)."""
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"{cfg!r} is not a dataclass instance")
    return typing.cast(dict[str, Any], _plain(cfg))


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    return value


def config_from_dict(cls: type[C], data: Any, *, where: str = "config", _field: str = "") -> C:
    """Build a dataclass ``cls`` from a dict made by :func:`config_to_dict`.

    Unknown keys are refused and missing keys take the field's default, so an old config still
    loads after a field is added. Raises :class:`ConfigError` naming ``where`` (the file) and the
    field as a dotted path, e.g. ``run/config.json: stage1.lr must be positive, got -1.0``.
    """
    at = f"{where}: {_field}" if _field else where
    if not isinstance(data, dict):
        got = type(data).__name__
        raise ConfigError(f"{at}: expected an object for {cls.__name__}, got {got}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{at}: unknown field(s) {sorted(unknown)} for {cls.__name__}")
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in data:
            path = f"{_field}.{f.name}" if _field else f.name
            kwargs[f.name] = _typed(hints[f.name], data[f.name], where, path)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        msg = str(err)
        if _field:
            # the class names its own section ("stage: lr ..."); here the path says which
            m = re.match(r"[a-z_0-9]+: ", msg)
            msg = f"{_field}.{msg[m.end():]}" if m else f"{_field}: {msg}"
        raise ConfigError(f"{where}: {msg}") from err


def _typed(tp: Any, value: Any, where: str, path: str = "") -> Any:
    at = f"{where}: {path}" if path else where
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _typed(arg, value, where, path)
            except (ConfigError, TypeError, ValueError):
                continue
        raise ConfigError(f"{at}: {value!r} does not fit {tp}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return config_from_dict(tp, value, where=where, _field=path)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{at}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(args[0], v, where, path) for v in value)
        if args and len(args) != len(value):
            raise ConfigError(f"{at}: expected {len(args)} values, got {len(value)}")
        if not args:
            return tuple(value)
        return tuple(_typed(a, v, where, path) for a, v in zip(args, value))
    if origin is list:
        return [_typed(args[0], v, where, path) for v in value] if args else list(value)
    if origin is dict:
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{at}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{at}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{at}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{at}: expected a string, got {value!r}")
        return value
    return value


def save_config(cfg: Any, path: str | Path) -> None:
    """Write a dataclass config as JSON to ``path`` atomically."""
    atomic_write_json(path, config_to_dict(cfg))


def load_config(cls: type[C], path: str | Path) -> C:
    """Read a dataclass config written by :func:`save_config`; errors name the file."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{p}: missing config file") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{p}: not readable JSON ({err})") from err
    return config_from_dict(cls, data, where=str(p))
