"""Typed configuration: frozen dataclasses read from and written to TOML, with clear errors.

A configuration class is a frozen ``dataclass`` whose fields are floats, ints, bools, strings,
tuples of numbers (written as TOML arrays) or nested configuration classes. Each class checks
its own values in ``__post_init__`` and raises :class:`ConfigError` naming the field; the
loader adds the path of the enclosing tables (``plant.mass_kg: must be > 0, got -1``) and
refuses unknown keys, so that a typo in a file is never silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from qukf._io import jsonable as jsonable  # re-exported: it lives beside the JSON writer
from qukf._io import write_atomic

T = TypeVar("T")


class ConfigError(ValueError):
    """An invalid configuration value or file; the message names the offending field."""


def require(cond: bool, field: str, message: str) -> None:
    """Raise :class:`ConfigError` ``"field: message"`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{field}: {message}")


def positive(value: float, field: str) -> None:
    """``value`` must be finite and > 0."""
    require(math.isfinite(value) and value > 0.0, field, f"must be finite and > 0, got {value!r}")


def nonnegative(value: float, field: str) -> None:
    """``value`` must be finite and >= 0."""
    require(math.isfinite(value) and value >= 0.0, field, f"must be finite and >= 0, got {value!r}")


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: must be a table, got {type(value).__name__}")
        return from_mapping(tp, value, where)
    if origin in (dict, Mapping):
        key_type, value_type = typing.get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: must be a table, got {type(value).__name__}")
        return {_convert(key_type, k, where): _convert(value_type, v, f"{where}.{k}") for k, v in value.items()}
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: must be an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: must have {len(args)} elements, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(members[0], value, where)
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{where}: must be one of {list(allowed)}, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
        return value
    return value


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build the dataclass ``cls`` from ``data``; missing keys keep their defaults.

    Raises :class:`ConfigError` for unknown keys, wrong types and invalid values, naming the
    field by its dotted path from the top of the file.
    """
    assert dataclasses.is_dataclass(cls)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (known keys of {where or 'the top level'}: {sorted(names)})"
        )
    kwargs = {k: _convert(hints[k], v, prefix + k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if where and not str(exc).startswith(prefix):
            raise ConfigError(prefix + str(exc)) from None
        raise


def to_mapping(obj: Any) -> dict[str, Any]:
    """A dataclass as nested dicts and lists, ready for TOML or JSON (``None`` fields omitted)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if getattr(v, f.name) is not None}
        if isinstance(v, tuple | list):
            return [conv(x) for x in v]
        if isinstance(v, Mapping):
            return {k: conv(x) for k, x in v.items()}
        return v

    out = conv(obj)
    assert isinstance(out, dict)
    return out


def read_toml(path: str | Path, what: str = "TOML file") -> dict[str, Any]:
    """The tables of the TOML file ``path``; a missing, unreadable or malformed file gives a
    one-line :class:`ConfigError` naming it (``what`` says what the file should have been)."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot be read ({exc.strerror})") from None


def load_toml(cls: type[T], path: str | Path) -> T:
    """Read ``cls`` from a TOML file; a malformed file gives a :class:`ConfigError` naming it."""
    p = Path(path)
    data = read_toml(p)
    try:
        return from_mapping(cls, data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def dump_toml(obj: Any, path: str | Path) -> None:
    """Write a configuration dataclass to a TOML file (loadable again by :func:`load_toml`),
    atomically (:func:`qukf._io.write_atomic`)."""
    write_atomic(path, tomli_w.dumps(to_mapping(obj)))


def dumps_toml(obj: Any) -> str:
    """A configuration dataclass as TOML text."""
    return tomli_w.dumps(to_mapping(obj))
