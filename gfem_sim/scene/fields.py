"""Checks of scene fields: each returns the value or raises SceneError naming the field and the allowed range."""

from __future__ import annotations

import math

import numpy as np

from gfem_sim.errors import SceneError


MAX_RESOLUTION = 20_000_000
"""Largest integer `resolution` (target tet count) a scene may ask for."""
RESOLUTIONS = {"5k": 5_000, "35k": 35_000, "160k": 160_000}


def show(value, limit: int = 80) -> str:
    """repr(value), cut short: a message quoting a whole malformed document helps no one."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def require(d: dict, key: str, where: str):
    if key not in d:
        raise SceneError(f"{where}.{key} is missing")
    return d[key]


def number(value, where: str, *, positive=False, integer=False, minimum=None, maximum=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"{where} must be a number, got {show(value)}")
    try:
        as_float = float(value)
    except OverflowError:  # an int beyond the float range
        raise SceneError(f"{where} is out of range, got {show(value)}") from None
    if not math.isfinite(as_float):
        raise SceneError(f"{where} must be finite, got {value!r}")
    if integer and int(value) != value:
        raise SceneError(f"{where} must be an integer, got {value!r}")
    if positive and value <= 0:
        raise SceneError(f"{where} must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise SceneError(f"{where} must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise SceneError(f"{where} must be <= {maximum}, got {show(value)}")
    return int(value) if integer else as_float


MIN_LENGTH, MAX_LENGTH = 1.0e-9, 1.0e6
"""Range of mesh lengths and |coordinates| [m] a scene may use (1 nm to 1000 km)."""


def length(value, where: str) -> float:
    length = number(value, where, positive=True)
    if not MIN_LENGTH <= length <= MAX_LENGTH:
        raise SceneError(f"{where} is {length:g} m; mesh lengths must be in [{MIN_LENGTH:g}, {MAX_LENGTH:g}] m")
    return length


def point(value, where: str) -> np.ndarray:
    point = vector3(value, where)
    if np.abs(point).max() > MAX_LENGTH:
        raise SceneError(f"{where} is {point.tolist()}; mesh coordinates must be within +-{MAX_LENGTH:g} m")
    return point


def vector3(value, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where} must be a list of 3 numbers, got {show(value)}")
    return np.array([number(v, f"{where}[{i}]") for i, v in enumerate(value)])


def string(value, where: str, choices=None) -> str:
    """A string field, optionally one of `choices` (checked without hashing `value`)."""
    if not isinstance(value, str):
        allowed = f" ({', '.join(choices)})" if choices else ""
        raise SceneError(f"{where} must be a string{allowed}, got {show(value)}")
    if choices is not None and value not in choices:
        raise SceneError(f"{where} is {show(value)}; allowed: {', '.join(choices)}")
    return value


def key_names(keys) -> list[str]:
    """Sorted names of mapping keys of any type (YAML keys may be ints, None, bools, ...)."""
    return sorted(str(k) for k in keys)


def mapping(value, where: str, allowed: set | None = None) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"{where} must be a mapping, got {type(value).__name__}")
    if allowed is not None:
        unknown = set(value) - allowed
        if unknown:
            raise SceneError(f"{where}: unknown field(s) {key_names(unknown)}; allowed: {sorted(allowed)}")
    return value


def resolution(value, where: str = "resolution") -> int:
    if isinstance(value, str) and value.strip().isdigit():  # a tet count from the command line
        value = int(value)
    if isinstance(value, str):
        if value not in RESOLUTIONS:
            raise SceneError(f"{where} is {show(value)}; use one of {', '.join(RESOLUTIONS)} or an integer tet count")
        return RESOLUTIONS[value]
    return number(value, where, integer=True, minimum=6, maximum=MAX_RESOLUTION)


def boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"{where} must be true or false, got {show(value)}")
    return value
