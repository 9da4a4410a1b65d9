"""Typed settings: each setting is a field of a core's stdlib dataclass (its one name, type, default
and bounds); a json5 file (a graph service's `config`, or `--config FILE`) and `--set a.b=value`
override it, in that order. The resolved config is written beside every result so a run can be
repeated exactly.

The cores state bounds as annotated-types metadata, e.g. `rate_hz: Annotated[float, Ge(0)]`, and
this module checks them with pydantic, through a TypeAdapter over the cores' own dataclasses. Why
pydantic rather than dataclasses checked by hand: one pass reads the cores' annotations (nested
dataclasses, Optional, Literal, tuples and lists, the bounds) and says where each problem is,
while the cores import neither pydantic nor the runtime (annotated-types is a small package of
marker classes) and keep plain dataclasses that tests and callers build directly. Validation is
pydantic's strict JSON mode: no "3" for 3, no true for 1, no 2.5 for an integer, and NaN or
infinity is refused before it. Unknown keys are found here, not by pydantic (which ignores extra
keys on stdlib dataclasses), so that the sentence can name the known keys and the nearest one; a
config's own `validate()` (rules between fields) runs last, each nested one first.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import json5
import pydantic

C = TypeVar("C")


class ConfigError(ValueError):
    """A config file or override that does not fit the config's fields, types or bounds."""


# ---------------------------------------------------------------- keys


def _dataclass_of(tp: Any) -> type | None:
    """The dataclass a field's type holds (through Annotated and Optional), or None."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _dataclass_of(inner[0]) if len(inner) == 1 else None
    return tp if dataclasses.is_dataclass(tp) and isinstance(tp, type) else None


@functools.cache
def _fields(cls: type) -> dict[str, Any]:
    """A dataclass's settable fields and their resolved types."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def unknown_key_message(key: str, known: list[str] | tuple[str, ...], what: str = "setting") -> str:
    """'unknown setting 'rate_hzz' (did you mean 'rate_hz'? known: ...)'."""
    near = difflib.get_close_matches(key.rpartition(".")[2], known, n=1, cutoff=0.6)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"unknown {what} {key!r} ({hint}known: {', '.join(sorted(known))})"


def _merge_values(cls: type, base: dict, values: dict, where: str, path: str) -> dict:
    """base (a dataclass's plain data) with values applied: a table over a dataclass field
    merges into it, anything else replaces; a key the dataclass lacks is a ConfigError."""
    fields = _fields(cls)
    out = dict(base)
    for key, value in values.items():
        name = f"{path}{key}"
        if key not in fields:
            raise ConfigError(f"{where}: {unknown_key_message(name, list(fields))}")
        inner = _dataclass_of(fields[key])
        if inner is not None and isinstance(value, dict):
            current = out.get(key)
            start = current if isinstance(current, dict) else {}
            out[key] = _merge_values(inner, start, value, where, f"{name}.")
        else:
            out[key] = value
    return out


# ---------------------------------------------------------------- values


def _non_finite(value: Any, path: str = "") -> str | None:
    """The path of the first NaN or infinite number in plain data, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return path or "value"
    if isinstance(value, dict):
        items = ((f"{path}.{k}" if path else str(k), v) for k, v in value.items())
    elif isinstance(value, (list, tuple)):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(value))
    else:
        return None
    for sub, v in items:
        found = _non_finite(v, sub)
        if found:
            return found
    return None


@functools.cache
def _adapter(cls: type) -> pydantic.TypeAdapter:
    return pydantic.TypeAdapter(cls)


_EXPECTED = {
    "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
    "float_type": "a number", "float_parsing": "a number",
    "bool_type": "true or false", "bool_parsing": "true or false",
    "string_type": "a string", "list_type": "a list", "tuple_type": "a list",
    "dict_type": "a table", "dataclass_type": "a table of fields", "none_required": "null",
}  # fmt: skip
_BOUNDS = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
           "less_than_equal": "<="}  # fmt: skip


def _sentence(error: dict) -> str:
    """One pydantic error as a sentence: where, what came, what was expected."""
    path = ""
    for part in error["loc"]:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    path = path or "value"
    kind, ctx, got = error["type"], error.get("ctx") or {}, error.get("input")
    if kind in _EXPECTED:
        return f"{path}: expected {_EXPECTED[kind]}, got {got!r}"
    if kind in _BOUNDS:
        bound = next(iter(ctx.values()))
        shown = f"{bound:g}" if isinstance(bound, float) else bound
        return f"{path} is {got!r}, out of bounds: it must be {_BOUNDS[kind]} {shown}"
    if kind == "literal_error":
        return f"{path} is {got!r}; expected one of {ctx.get('expected')}"
    if kind == "missing":
        return f"{path}: missing (too few items?)"
    if kind == "too_long" or kind == "too_short":
        return f"{path}: {error['msg'].lower()}"
    if kind == "value_error":
        return f"{path}: {ctx.get('error', error['msg'])}"
    return f"{path}: {error['msg']}"


def validated(cls: type[C], data: dict, where: str = "config") -> C:
    """An instance of the dataclass cls from plain data, checked against its types and bounds
    (strict), then its own validate(); ConfigError with a sentence per problem."""
    bad = _non_finite(data)
    if bad:
        raise ConfigError(f"{where}: {bad} is not a finite number")
    try:
        config = _adapter(cls).validate_json(json.dumps(data), strict=True)
    except pydantic.ValidationError as exc:
        raise ConfigError(f"{where}: " + "; ".join(_sentence(e) for e in exc.errors())) from None
    _run_validate(config, where)
    return config


def _run_validate(config: Any, where: str) -> None:
    """Each dataclass's own validate() (its rules between fields), innermost first."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            _run_validate(value, where)
    check = getattr(config, "validate", None)
    if callable(check):
        try:
            check()
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None


def merge(config: C, values: dict[str, Any], where: str = "config") -> C:
    """A copy of config with values (a nested dict) applied, checked against the field types and
    bounds."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a table of settings, got {values!r}")
    cls = type(config)
    return validated(cls, _merge_values(cls, to_dict(config), values, where, ""), where)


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


def resolve(
    defaults: C,
    file: str | Path | dict | None = None,
    overrides: list[str] | None = None,
    where: str | None = None,
) -> C:
    """defaults, then file (a json5 file, or its contents as a dict), then each `a.b=value`
    override; `where` names the source of a dict in the messages (default "config")."""
    config = merge(defaults, {}, where or "defaults")
    if isinstance(file, dict):
        config = merge(config, file, where or "config")
    elif file is not None:
        path = Path(file)
        values = read_json5(path)
        if not isinstance(values, dict):
            raise ConfigError(f"config file {path} must hold a table of settings")
        config = merge(config, values, str(path))
    for text in overrides or []:
        config = merge(config, parse_override(text), f"--set {text}")
    return config


def to_dict(config: Any) -> Any:
    """Plain data from a dataclass, or from a dict or list holding dataclasses."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {
            f.name: to_dict(getattr(config, f.name)) for f in dataclasses.fields(config) if f.init
        }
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
