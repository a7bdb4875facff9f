"""Strict loading of configuration dataclasses from TOML-like mappings.

Every configuration of the project is a tree of frozen dataclasses. This module turns a
mapping (a parsed TOML file) into such a tree and refuses anything it cannot vouch for:
unknown keys, missing keys, wrong types, wrong vector lengths, NaN/inf. Each error is a
``ValueError`` whose message starts with the dotted path of the offending field
(``vehicle.m_b: ...``), so a user sees at once which line of the file to fix.

Physical sanity (a negative mass, a motor time constant of zero) is the business of each
dataclass: its ``__post_init__`` calls :func:`require` and friends, which raise with the
field's name as well.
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

import numpy as np

T = TypeVar("T")

__all__ = [
    "all_finite",
    "from_mapping",
    "load_toml",
    "require",
    "require_finite",
    "require_positive",
    "to_mapping",
    "with_overrides",
]


def require(condition: bool, field: str, message: str) -> None:
    """Raise ``ValueError("field: message")`` unless ``condition`` holds."""
    if not condition:
        raise ValueError(f"{field}: {message}")


def all_finite(arr: np.ndarray) -> bool:
    """``np.isfinite(arr).all()`` for the short vectors checked at every step or tick.

    A sum is finite only if every term is (inf and NaN propagate), so the elementwise test
    is needed only when it is not (a bad value, or finite ones that overflow the sum); the
    Python sum of a short vector costs a fraction of numpy's two calls.
    """
    return math.isfinite(sum(arr.tolist())) or bool(np.isfinite(arr).all())


def require_finite(value: float | tuple[float, ...], field: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    require(all(math.isfinite(v) for v in values), field, f"must be finite, got {value!r}")


def require_count(value: object, field: str, low: int = 1, high: int | None = None) -> None:
    """An int (not a bool) in [low, high] (no upper bound if ``high`` is None)."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    ok = ok and low <= value and (high is None or value <= high)  # type: ignore[operator]
    if high is not None:
        what = f"an integer in [{low}, {high}]"
    else:
        what = "a positive integer" if low == 1 else f"an integer ≥ {low}"
    require(ok, field, f"must be {what}, got {value!r}")


def require_positive(
    value: float | tuple[float, ...], field: str, *, allow_zero: bool = False
) -> None:
    require_finite(value, field)
    values = value if isinstance(value, tuple) else (value,)
    ok = all(v >= 0.0 for v in values) if allow_zero else all(v > 0.0 for v in values)
    require(ok, field, f"must be {'non-negative' if allow_zero else 'positive'}, got {value!r}")


def _convert(value: Any, hint: Any, path: str, partial: bool) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise ValueError(f"{path}: expected a table, got {type(value).__name__}")
        return from_mapping(hint, value, path=path, partial=partial)
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ValueError(f"{path}: must be one of {allowed}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ValueError(f"{path}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", partial) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{path}: expected {len(args)} elements, got {len(value)}")
        return tuple(
            _convert(v, a, f"{path}[{i}]", partial)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        dataclass_args = [a for a in args if dataclasses.is_dataclass(a)]
        if isinstance(value, Mapping) and len(dataclass_args) == 1:
            # An optional table (e.g. `SensorConfig | None`): its own error names the field.
            return _convert(value, dataclass_args[0], path, partial)
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, path, partial)
            except ValueError:
                continue
        raise ValueError(f"{path}: {value!r} does not fit {hint}")
    if hint is float:
        # bool is an int subclass: a `true` where a number belongs is a mistake, not 1.0.
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{path}: must be finite, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(
        f"{path}: unsupported field type {hint!r}"
    )  # a bug in a dataclass, not user input


def _admits_none(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    return origin in (types.UnionType, typing.Union) and type(None) in typing.get_args(hint)


def from_mapping(
    cls: type[T], data: Mapping[str, Any], *, path: str = "", partial: bool = False
) -> T:
    """Build dataclass ``cls`` from ``data``.

    ``partial=False`` (a complete configuration file): every field must be present, except
    optional ones (``X | None``), which TOML cannot spell as null: absent means None.
    ``partial=True`` (overrides): absent fields keep their defaults.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{path or cls.__name__}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    for key in data:
        if key not in fields:
            raise ValueError(f"{prefix}{key}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name in fields:
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], f"{prefix}{name}", partial)
        elif _admits_none(hints[name]):
            kwargs[name] = None  # TOML has no null: an absent optional value is None
        elif not partial:
            raise ValueError(f"{prefix}{name}: missing key")
    try:
        return cls(**kwargs)
    except ValueError as err:
        # __post_init__ names the field relative to its dataclass; give the full path.
        raise ValueError(f"{prefix}{err}") from None


def to_mapping(obj: Any) -> Any:
    """Inverse of :func:`from_mapping`: plain dicts, lists and scalars (TOML-ready)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, tuple):
        return [to_mapping(v) for v in obj]
    return obj


def with_overrides(obj: T, overrides: Mapping[str, Any]) -> T:
    """Return a copy of ``obj`` with dotted-path overrides, e.g. ``{"vehicle.m_b": 3.0}``.

    The result is validated exactly as a file would be.
    """
    tree = to_mapping(obj)
    for dotted, value in overrides.items():
        node = tree
        *parents, leaf = dotted.split(".")
        for i, key in enumerate(parents):
            if not isinstance(node, dict) or key not in node:
                raise ValueError(f"{'.'.join(parents[: i + 1])}: unknown key")
            node = node[key]
        if not isinstance(node, dict) or leaf not in node:
            raise ValueError(f"{dotted}: unknown key")
        node[leaf] = value
    return from_mapping(type(obj), tree)


def load_toml(cls: type[T], path: str | Path, *, partial: bool = False) -> T:
    """Read ``path`` (TOML) into dataclass ``cls``; syntax errors name the file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None
    return from_mapping(cls, data, partial=partial)
