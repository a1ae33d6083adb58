"""TOML tables into frozen dataclasses, checked key by key before anything runs.

A field's limits live in its metadata (``bounded(min=..., max=...)``) so the error can name
the key, the value and the allowed range in one line. Unknown keys are errors: a misspelt
``bulk_modulus_pa`` must not silently fall back to the default.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from ramprig_configs.errors import ConfigError, one_line

T = TypeVar("T")


def bounded(
    default: Any = dataclasses.MISSING,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
) -> Any:
    """A dataclass field with an allowed range, checked by ``from_table``."""
    meta = {"min": min, "max": max, "min_exclusive": min_exclusive}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def read_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not valid TOML: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
            f"offset {exc.start})"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a folder, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {(exc.strerror or str(exc)).lower()}") from None


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """A config class's field types, resolved once: ``get_type_hints`` evaluates every
    annotation's string each call (milliseconds a campaign's config, for nothing new)."""
    return typing.get_type_hints(cls)


def from_table(cls: type[T], table: Mapping[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from ``table``; nested dataclass fields take sub-tables."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where or 'config'}: expected a table, got {_kind(table)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    hints = _type_hints(cls)
    unknown = sorted(set(table) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        close = difflib.get_close_matches(unknown[0], fields, n=1)
        meant = f"; did you mean {close[0]}?" if close else ""
        raise ConfigError(f"{_key(where, unknown[0])}: unknown key{meant} (allowed: {allowed})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = _key(where, name)
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            continue
        values[name] = _convert(hints[name], table[name], key, f.metadata)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:  # the dataclass's own checks, on the whole table
        place = where or "config"
        sep = " " if place.endswith(":") else ": "
        raise ConfigError(f"{place}{sep}{one_line(exc)}") from None


def _convert(hint: Any, value: Any, key: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        first: ConfigError | None = None
        for option in options:  # the first that takes the value (a number, or "auto")
            try:
                return _convert(option, value, key, meta)
            except ConfigError as exc:
                first = first or exc
        assert first is not None
        raise first
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {_kind(value)}")
        return dict(value)
    if hint is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a path string, got {_kind(value)}")
        return Path(value)
    if dataclasses.is_dataclass(hint):
        return from_table(hint, value, key)  # type: ignore[arg-type]
    if origin is tuple:
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {_kind(value)}")
        return tuple(_convert(item, v, f"{key}[{i}]", meta) for i, v in enumerate(value))
    if typing.get_origin(hint) is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {_kind(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {_kind(value)}")
        return value
    if hint in (int, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {_kind(value)}")
        if hint is int and not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        _check_range(value, key, meta)
        return hint(value)
    raise TypeError(f"{key}: unsupported field type {hint!r}")


def _check_range(value: float, key: str, meta: Mapping[str, Any]) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    low_ok = lo is None or (value > lo if meta.get("min_exclusive") else value >= lo)
    if low_ok and (hi is None or value <= hi):
        return
    left = "(" if meta.get("min_exclusive") else "["
    lo_text = "-inf" if lo is None else f"{lo:g}"
    hi_text = "inf" if hi is None else f"{hi:g}"
    raise ConfigError(f"{key}: {value!r} is outside the allowed range {left}{lo_text}, {hi_text}]")


def _key(where: str, name: str) -> str:
    if not where:
        return name
    return f"{where} {name}" if where.endswith(":") else f"{where}.{name}"


def _kind(value: Any) -> str:
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )
