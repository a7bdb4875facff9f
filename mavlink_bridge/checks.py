"""Input checks shared by the codecs: each returns a clean value or raises FieldError.

The encoders check what the project hands them (arguments, named by argument), the
decoders what came off the wire (named ``MESSAGE.field``). Both go through these few
functions so that every rejection has the same shape: a :class:`FieldError` whose
``field`` and ``reason`` a caller can count, and whose text says what was expected.
"""

from __future__ import annotations

import math
import operator

import numpy as np
from numpy.typing import ArrayLike

from mavlink_bridge.errors import FieldError

__all__ = [
    "QUAT_NORM_TOLERANCE",
    "expect_type",
    "frozen",
    "scalar",
    "small_int",
    "time_us",
    "unit_quaternion",
    "vector",
    "wire_vector",
]

#: How far from unit norm a quaternion may be. float32 on the wire and honest senders are
#: ~1e-7 off; 1e-3 off is a bug upstream, not rounding.
QUAT_NORM_TOLERANCE = 1e-3
_UINT64_MAX = (1 << 64) - 1
_FLOAT32_MARGIN = 1.0 + 2.0**-22  # two float32 steps, relative


def time_us(value: object, field: str) -> int:
    """A timestamp: an integer number of µs that fits the wire's uint64."""
    if isinstance(value, bool | float):
        raise FieldError(field, "wrong_type", f"must be an integer (µs), got {value!r}")
    try:
        t = operator.index(value)
    except TypeError:
        raise FieldError(field, "wrong_type", f"must be an integer (µs), got {value!r}") from None
    if not 0 <= t <= _UINT64_MAX:
        raise FieldError(field, "out_of_range", f"must be in [0, 2^64), got {t}")
    return t


def small_int(value: object, field: str, lo: int, hi: int) -> int:
    """An integer (not a bool, not a float) in [lo, hi]."""
    if isinstance(value, bool):
        raise FieldError(field, "wrong_type", f"must be an integer, got {value!r}")
    try:
        v = operator.index(value)
    except TypeError:
        raise FieldError(field, "wrong_type", f"must be an integer, got {value!r}") from None
    if not lo <= v <= hi:
        raise FieldError(field, "out_of_range", f"must be in [{lo}, {hi}], got {v}")
    return v


def scalar(value: object, field: str, lo: float, hi: float, unit: str) -> float:
    """A finite real number in [lo, hi]."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise FieldError(field, "wrong_type", f"must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise FieldError(field, "not_finite", f"must be finite, got {v!r}")
    if not lo <= v <= hi:
        raise FieldError(field, "out_of_range", f"must be in [{lo:g}, {hi:g}] {unit}, got {v!r}")
    return v


def vector(value: ArrayLike, n: int, field: str, bound: float, unit: str) -> np.ndarray:
    """A finite float64 (n,) array with every |component| ≤ bound (a fresh copy)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FieldError(field, "wrong_type", f"must be {n} real numbers, got {value!r}") from None
    if a.shape != (n,):
        raise FieldError(field, "wrong_shape", f"must have shape ({n},), got {a.shape}")
    # Python floats, not numpy's element-wise tests: the codecs check 3- and 4-vectors
    # thousands of times a second, where numpy's per-call overhead is the whole cost.
    values = a.tolist()
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise FieldError(f"{field}[{i}]", "not_finite", f"must be finite, got {a[i]!r}")
    for i, v in enumerate(values):
        if abs(v) > bound:
            raise FieldError(
                f"{field}[{i}]", "out_of_range", f"|value| must be ≤ {bound:g} {unit}, got {a[i]!r}"
            )
    return a


def unit_quaternion(value: ArrayLike, field: str) -> np.ndarray:
    """A quaternion within the tolerance of unit norm, normalized, canonical sign w ≥ 0."""
    q = vector(value, 4, field, 1.0 + QUAT_NORM_TOLERANCE, "")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        raise FieldError(field, "out_of_range", f"must be a unit quaternion, got norm {n!r}")
    q /= n if q[0] >= 0.0 else -n
    return q


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: a decoded message is a value, shared by all who read it."""
    a.setflags(write=False)
    return a


def expect_type(msg: object, type_name: str) -> None:
    """Refuse a message of another type than ``type_name`` (field ``message``)."""
    get_type = getattr(msg, "get_type", None)
    got = get_type() if callable(get_type) else type(msg).__name__
    if got != type_name:
        raise FieldError("message", "wrong_message", f"expected {type_name}, got {got}")


def wire_vector(msg: object, names: tuple[str, ...], bound: float, unit: str) -> np.ndarray:
    """Fields of a decoded message as a checked float64 array (errors name the field).

    The wire carries float32, so a value sent exactly at ``bound`` may arrive one float32
    step beyond it; that step is allowed.
    """
    values = np.array([getattr(msg, n) for n in names], dtype=np.float64)
    bound *= _FLOAT32_MARGIN
    for n, v in zip(names, values.tolist(), strict=True):
        if not math.isfinite(v):
            field = f"{msg.get_type()}.{n}"  # type: ignore[attr-defined]
            raise FieldError(field, "not_finite", f"must be finite, got {v!r}")
        if abs(v) > bound:
            field = f"{msg.get_type()}.{n}"  # type: ignore[attr-defined]
            raise FieldError(
                field, "out_of_range", f"|value| must be ≤ {bound:g} {unit}, got {v!r}"
            )
    return values
