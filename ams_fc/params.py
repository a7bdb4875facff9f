"""Firmware parameters, PX4 style: every gain, rate and limit a named, typed value.

The firmware's configuration is one tree of frozen dataclasses (:class:`FirmwareConfig`).
This module flattens it into PX4-like parameters — names of at most 16 characters
(MAVLink's ``param_id``), upper case, a group prefix (``MRAC_``, ``NAC_``, ``EKF_``, …),
vectors split per element (``NAC_LAMBDA_0`` … ``NAC_LAMBDA_4``) — and back. Setting a
parameter rebuilds the configuration through the dataclasses' own validation, so a value
the controller would refuse is refused here, with the reason, and nothing changes.

Types follow MAVLink's parameter protocol: ``float`` (REAL32 on the wire), ``int``
(INT32), booleans as INT32 0/1 and enumerations (e.g. ``MRAC_ATTITUDE``: 0 = exact,
1 = small_angle) as INT32 indices into their choices.

Metadata (PX4's ``module.yaml``: description, unit, range) lives on the configuration
fields themselves — declare a field with :func:`param` — so a parameter and its
documentation cannot drift apart; ``docs/parameters.md`` and ``parameters.json`` are
generated from it (``python -m tools.gen_params``). :meth:`ParameterStore.set` refuses a
value outside the declared range, before the dataclass's own validation.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Iterator
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any, Literal

from ams_common.typed_config import from_mapping, to_mapping

__all__ = [
    "MAX_NAME_LENGTH",
    "ParamMeta",
    "ParamSpec",
    "ParameterStore",
    "load_param_file",
    "param",
]

MAX_NAME_LENGTH = 16

# Words shortened so that names fit in 16 characters; an empty abbreviation drops the word
# (units, and group names the prefix already says); any other word keeps its first four
# letters. The table is part of the parameter names' contract: change it and names change.
_ABBREV = {
    "acceleration": "ACC", "accel": "ACC", "action": "ACT", "after": "", "aiding": "AID",
    "airmode": "AIRM", "altitude": "ALT", "attitude": "ATT", "axial": "AX", "baro": "BAR",
    "before": "B", "bias": "B", "bits": "BIT", "commander": "COM", "consecutive": "C",
    "coupling": "CPL", "covariance": "COV", "cutoff": "CUT", "damping": "DAMP", "deg": "",
    "density": "D", "disarm": "DIS", "disturbance": "DST", "ekf": "", "encoder": "ENC",
    "estimate": "EST", "estimator": "EST", "feedforward": "FF", "field": "FLD", "floor": "FLR",
    "frequency": "FREQ", "gamma": "GAM", "gyro": "GYR", "health": "HL", "hold": "HLD",
    "horizontal": "H", "hz": "", "inertia": "INER", "inner": "INN", "lambda": "LAM",
    "imu": "", "land": "LND", "landed": "LNDD", "leak": "LEAK", "limit": "L", "loss": "LS",
    "latency": "LAT", "adaptive": "ADP", "estimates": "EST",
    "margin": "MRG", "max": "MX", "out": "O", "speed": "SPD", "takeoff": "TKO", "time": "T",
    "natural": "N", "noise": "N", "nwu": "", "offboard": "OF", "outer": "OUT",
    "position": "POS", "radius": "RAD", "random": "R", "rate": "R", "rates": "RATE",
    "output": "OUTPUT", "controller": "CTRL",
    "ratio": "R", "reinit": "RI", "reset": "RST", "rejections": "REJ", "s": "", "sigma": "SG",
    "thrust": "THR", "joint": "JNT", "bandwidth": "BW",
    "tilt": "TILT", "timeout": "TO", "velocity": "VEL", "vertical": "V", "walk": "W",
}  # fmt: skip


@dataclass(frozen=True)
class ParamMeta:
    """What PX4 declares of a parameter (``module.yaml``), for one configuration field.

    A vector field's elements share it; ``labels`` name them (``("x", "y", "z")``).
    ``min``/``max`` bound the valid values (inclusive, None = unbounded): a PARAM_SET
    outside is refused. They say what is sane to fly, which may be tighter than what the
    dataclass's ``__post_init__`` accepts (what is well defined).
    """

    description: str  # short, user-facing (parameters.json ``shortDesc``)
    unit: str = ""  # SI, as PX4 writes units: "m/s", "rad", "Hz", "s"; "" = none
    min: float | None = None
    max: float | None = None
    long: str = ""  # parameters.json ``longDesc``
    labels: tuple[str, ...] = ()  # per element of a vector field
    decimals: int | None = None  # display precision (``decimalPlaces``); None = auto

    def __post_init__(self) -> None:
        if not self.description:
            raise ValueError("a parameter needs a description")
        bounds = [b for b in (self.min, self.max) if b is not None]
        if not all(math.isfinite(b) for b in bounds):
            raise ValueError(f"{self.description}: bounds must be finite")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"{self.description}: min {self.min} > max {self.max}")


_META_KEY = "param"


def param(
    default: Any = MISSING,
    description: str = "",
    unit: str = "",
    *,
    min: float | None = None,
    max: float | None = None,
    long: str = "",
    labels: tuple[str, ...] = (),
    decimals: int | None = None,
) -> Any:
    """A configuration field with its parameter metadata (a ``dataclasses.field``)::

    land_speed: float = param(0.5, "Landing descent speed", "m/s", min=0.1, max=3.0)
    """
    meta = ParamMeta(description, unit, min, max, long, labels, decimals)
    return dataclasses.field(default=default, metadata={_META_KEY: meta})


def field_meta(f: dataclasses.Field) -> ParamMeta | None:
    """The metadata :func:`param` attached to a field, if any."""
    return f.metadata.get(_META_KEY)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    path: tuple[str | int, ...]  # field names (and an index for vectors) in the tree
    default: float | int
    kind: Literal["float", "int", "bool", "enum"]
    choices: tuple[str, ...] = ()  # enum values, index = parameter value
    meta: ParamMeta | None = None  # None: the field was declared without :func:`param`

    @property
    def label(self) -> str:
        """The element's label of a vector parameter (``""`` for a scalar)."""
        index = self.path[-1]
        if not isinstance(index, int):
            return ""
        labels = self.meta.labels if self.meta is not None else ()
        return labels[index] if index < len(labels) else str(index)

    def check_range(self, value: float | int) -> None:
        """``ValueError`` if ``value`` is outside the declared [min, max]."""
        m = self.meta
        if m is None or self.kind in ("bool", "enum"):
            return
        unit = f" {m.unit}" if m.unit else ""
        if m.min is not None and value < m.min:
            raise ValueError(f"{self.name}: {value:g} is below the minimum {m.min:g}{unit}")
        if m.max is not None and value > m.max:
            raise ValueError(f"{self.name}: {value:g} is above the maximum {m.max:g}{unit}")


def _word(word: str) -> str:
    w = word.lower()
    return _ABBREV.get(w, w[:4]).upper()


def _name(prefix: str, path: tuple[str | int, ...]) -> str:
    parts = [prefix]
    for p in path[1:]:
        if isinstance(p, int):
            parts.append(str(p))
        else:
            parts.extend(_word(w) for w in p.split("_") if w)
    return "_".join(part for part in parts if part)


def _flatten(
    obj: Any, path: tuple[str | int, ...]
) -> Iterator[tuple[tuple, Any, Any, ParamMeta | None]]:
    """(path, value, type hint, metadata) of every leaf of a dataclass tree."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value, hint, meta = getattr(obj, f.name), hints[f.name], field_meta(f)
        sub = (*path, f.name)
        if dataclasses.is_dataclass(value):
            yield from _flatten(value, sub)
        elif isinstance(value, tuple):
            for i, v in enumerate(value):
                yield (*sub, i), v, float if isinstance(v, float) else type(v), meta
        else:
            yield sub, value, hint, meta


class ParameterStore:
    """The parameter view of a configuration tree. ``prefixes`` maps each top-level field
    of the tree to its group prefix."""

    def __init__(self, config: Any, prefixes: dict[str, str]) -> None:
        self._type = type(config)
        self._default = config
        self.specs: dict[str, ParamSpec] = {}
        for path, value, hint, meta in _flatten(config, ()):
            name = _name(prefixes[path[0]], path)
            if len(name) > MAX_NAME_LENGTH:
                raise ValueError(f"{'.'.join(map(str, path))}: parameter name {name} is too long")
            if name in self.specs:
                raise ValueError(f"{name}: two fields map to the same parameter name")
            if typing.get_origin(hint) is Literal:
                choices = tuple(typing.get_args(hint))
                spec = ParamSpec(name, path, choices.index(value), "enum", choices, meta)
            elif isinstance(value, bool):
                spec = ParamSpec(name, path, int(value), "bool", meta=meta)
            elif isinstance(value, int):
                spec = ParamSpec(name, path, value, "int", meta=meta)
            else:
                spec = ParamSpec(name, path, float(value), "float", meta=meta)
            self.specs[name] = spec
        self._config = config
        self.generation = 0  # bumps on every accepted change

    @property
    def config(self) -> Any:
        return self._config

    def names(self) -> list[str]:
        return list(self.specs)

    def get(self, name: str) -> float | int:
        spec = self._spec(name)
        node: Any = self._config
        for p in spec.path:
            node = node[p] if isinstance(p, int) else getattr(node, p)
        if spec.kind == "enum":
            return spec.choices.index(node)
        return int(node) if spec.kind in ("int", "bool") else float(node)

    def set(self, name: str, value: float) -> float | int:
        """Validate and apply; returns the stored value. ``ValueError`` says why not."""
        spec = self._spec(name)
        if spec.kind == "float":
            typed: Any = float(value)
        else:
            if float(value) != int(value):
                raise ValueError(f"{name}: must be an integer, got {value!r}")
            typed = int(value)
            if spec.kind == "bool":
                if typed not in (0, 1):
                    raise ValueError(f"{name}: must be 0 or 1, got {typed}")
                typed = bool(typed)
            elif spec.kind == "enum":
                if not 0 <= typed < len(spec.choices):
                    raise ValueError(f"{name}: must be 0..{len(spec.choices) - 1}, got {typed}")
                typed = spec.choices[typed]
        spec.check_range(typed)
        tree = to_mapping(self._config)
        node = tree
        for p in spec.path[:-1]:
            node = node[p]
        node[spec.path[-1]] = typed
        try:
            self._config = from_mapping(self._type, tree)
        except ValueError as err:
            raise ValueError(f"{name}: {err}") from None
        self.generation += 1
        return self.get(name)

    def reset(self) -> None:
        self._config = self._default
        self.generation += 1

    def _spec(self, name: str) -> ParamSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise ValueError(f"{name}: unknown parameter") from None


def load_param_file(store: ParameterStore, path: Path) -> None:
    """Set every ``NAME = value`` of a TOML parameter file (a PX4 airframe file's role),
    each checked as a PARAM_SET is: ``ValueError`` naming the file and the first bad entry
    (unreadable or not TOML, an unknown name, a value that is not a number — TOML's
    booleans count as 0/1 — or one outside the parameter's range). Entries before the bad
    one stay set; a caller that must not fly a half-loaded file stops on the error."""
    try:
        entries = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: {err}") from None
    for name, value in entries.items():
        if not isinstance(value, int | float):
            raise ValueError(f"{path}: {name}: must be a number, got {value!r}")
        try:
            store.set(name, value)
        except (ValueError, OverflowError) as err:
            raise ValueError(f"{path}: {err}") from None
