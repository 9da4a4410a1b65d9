"""Typed configuration: defaults in code (dataclasses), then a json5 file, then `--set a.b=value`.

The resolved config is written beside every result so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import json5

C = TypeVar("C")


class ConfigError(ValueError):
    """A config file or override that does not fit the config's fields or types."""


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table of fields, got {value!r}")
        return merge(tp(), value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        items = [_coerce(inner, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value


def merge(config: C, values: dict[str, Any], where: str = "config") -> C:
    """A copy of config with values (a nested dict) applied, checked against the field types."""
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in values.items():
        if key not in names:
            raise ConfigError(f"{where}: unknown field {key!r} (known: {', '.join(sorted(names))})")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(hints[key], value, f"{where}.{key}")
    return dataclasses.replace(config, **changes)


def parse_override(text: str) -> dict[str, Any]:
    """'a.b=3' → {'a': {'b': 3}}; the value is json5, or a bare string when it does not parse."""
    path, sep, raw = text.partition("=")
    if not sep or not path:
        raise ConfigError(f"override {text!r} is not of the form key.path=value")
    try:
        value = json5.loads(raw)
    except ValueError:
        value = raw
    out: dict[str, Any] = {}
    node = out
    parts = path.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def read_json5(path: str | Path, what: str = "config file") -> Any:
    """The contents of a json5 file; ConfigError naming the file when it is missing or invalid."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{what} {path} does not exist")
    try:
        return json5.loads(path.read_text())
    except ValueError as exc:
        raise ConfigError(f"{what} {path} is not valid json5: {exc}") from None


def resolve(defaults: C, file: str | Path | None = None, overrides: list[str] | None = None) -> C:
    config = defaults
    if file is not None:
        path = Path(file)
        values = read_json5(path)
        if not isinstance(values, dict):
            raise ConfigError(f"config file {path} must hold a table of fields")
        config = merge(config, values, str(path))
    for text in overrides or []:
        config = merge(config, parse_override(text), f"--set {text}")
    return config


def to_dict(config: Any) -> Any:
    """Plain data from a dataclass, or from a dict or list holding dataclasses."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return dataclasses.asdict(config)
    if isinstance(config, dict):
        return {str(k): to_dict(v) for k, v in config.items()}
    if isinstance(config, (list, tuple)):
        return [to_dict(v) for v in config]
    return config


def write_resolved(config: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_dict(config), indent=2, sort_keys=True) + "\n")
    return path
