"""Input checks and stamp conversion shared by the adapters (internal).

Each check names the argument it rejects, so the caller sees which input to fix.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import AdapterError

_F32_MAX = float(np.finfo(np.float32).max)
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


def as_float_array(value, shape, name: str) -> np.ndarray:
    """`value` as float64 of `shape` (None in `shape` matches any length); no finiteness check."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if shape[0] is None and arr.size == 0:  # [] or np.empty(0) mean "no rows"
        arr = arr.reshape((0,) + tuple(shape[1:]))
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise AdapterError(f"{name} must have shape {want}, got {arr.shape}")
    return arr


def finite(arr: np.ndarray, name: str, float32: bool = False) -> np.ndarray:
    """Raise unless every entry is finite (and, with `float32`, within the float32 range)."""
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise AdapterError(f"{name} must be finite; entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}")
    if float32 and arr.size and float(np.abs(arr).max()) > _F32_MAX:
        raise AdapterError(f"{name} must fit float32 (|x| <= {_F32_MAX:.4g}); max |x| is {np.abs(arr).max():.4g}")
    return arr


def vertices(value, name: str = "vertices", float32: bool = False) -> np.ndarray:
    """Vertex positions [m], float64 shape (n, 3), all finite."""
    return finite(as_float_array(value, (None, 3), name), name, float32)


def faces(value, vertex_count: int, name: str = "faces") -> np.ndarray:
    """Triangle vertex indices, int64 shape (m, 3), each in [0, vertex_count)."""
    arr = np.asarray(value)
    if arr.size == 0 and (arr.ndim <= 1 or (arr.ndim == 2 and arr.shape[1] == 3)):
        return np.zeros((0, 3), dtype=np.int64)  # [] and np.empty((0, 3)) alike
    if arr.dtype.kind not in "iu":
        raise AdapterError(f"{name} must be an integer array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise AdapterError(f"{name} must have shape (M, 3), got {arr.shape}")
    if arr.size and (int(arr.min()) < 0 or int(arr.max()) >= vertex_count):
        raise AdapterError(
            f"{name} indices must be in [0, {vertex_count}) (the vertex count); "
            f"got min {int(arr.min())}, max {int(arr.max())}"
        )
    return arr.astype(np.int64, copy=False)


def text(value, name: str) -> bytes:
    """A ROS string field as UTF-8 bytes; embedded NULs are rejected (ROS would truncate there)."""
    if not isinstance(value, str):
        raise AdapterError(f"{name} must be a str, got {type(value).__name__}")
    if "\x00" in value:
        raise AdapterError(f"{name} must not contain NUL characters: {value!r}")
    try:
        return value.encode("utf-8")
    except UnicodeEncodeError as exc:  # lone surrogates
        raise AdapterError(f"{name} is not encodable as UTF-8: {value!r}") from exc


def stamp_parts(stamp, name: str = "stamp") -> tuple[int, int]:
    """(sec, nanosec) of a stamp given in seconds [s] or as a builtin_interfaces/Time-like object."""
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        sec, nsec = int(stamp.sec), int(stamp.nanosec)
        if not (0 <= nsec < 1_000_000_000):
            raise AdapterError(f"{name}.nanosec must be in [0, 1e9), got {nsec}")
    else:
        try:
            t = float(stamp)
        except (TypeError, ValueError) as exc:
            raise AdapterError(f"{name} must be seconds (float) or a Time, got {type(stamp).__name__}") from exc
        if not math.isfinite(t):
            raise AdapterError(f"{name} must be finite, got {t}")
        sec = math.floor(t)
        nsec = round((t - sec) * 1e9)
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
    if not (_INT32_MIN <= sec <= _INT32_MAX):
        raise AdapterError(f"{name} seconds must fit int32 [{_INT32_MIN}, {_INT32_MAX}], got {sec}")
    return sec, nsec


def stamp_seconds(stamp) -> float:
    """Seconds [s] of a builtin_interfaces/Time-like object."""
    return stamp.sec + stamp.nanosec * 1e-9
