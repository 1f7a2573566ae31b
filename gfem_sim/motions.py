"""Scripted device motions (pure functions of time; no ROS here, so benchmarks and replay on a
machine without ROS can use them). See gfem_ros/teleop.py for the motions' meaning.

The motions are written relative to a contact point on the tissue surface (default: the middle of
the `block` scene's top face, the origin) for a sphere of `tool_radius`: `position(motion, t)` is
where the tool centre is at time t, so the scripted device touches the surface where a user would.
"""

from __future__ import annotations

import numpy as np

MOTIONS = ("hold", "palpate", "press", "drag", "cut", "tear")


def _raised(t: float, period: float) -> float:
    """0 -> 1 -> 0 over one period, smooth."""
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * t / period))


def _ramp(t: float, duration: float) -> float:
    """0 -> 1 over `duration`, smooth, then 1."""
    s = min(max(t / duration, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def position(motion: str, t: float, contact=(0.0, 0.0, 0.0), tool_radius: float = 0.005, depth: float = 0.003,
             amplitude: float = 0.02, period: float = 2.0) -> np.ndarray:
    """Tool centre [m] at time t [s] of a scripted motion (see the module docstring)."""
    c = np.asarray(contact, float)
    touching = c + np.array([0.0, 0.0, tool_radius])  # the sphere rests on the surface
    if motion == "hold":
        return touching + np.array([0.0, 0.0, 0.005])
    if motion == "palpate":
        return touching - np.array([0.0, 0.0, depth * _raised(t, period)])
    if motion == "press":  # in over half a period, then held still (the haptic bench's held pose)
        return touching - np.array([0.0, 0.0, depth * _ramp(t, 0.5 * period)])
    if motion == "drag":
        press = depth * _ramp(t, 0.5 * period)
        slide = amplitude * np.sin(2.0 * np.pi * max(t - 0.5 * period, 0.0) / period)
        return touching + np.array([slide, 0.0, -press])
    if motion == "cut":
        x = -amplitude + 2.0 * amplitude * _ramp(t, period)
        return touching + np.array([x, 0.0, 0.002])
    if motion == "tear":
        press = 2.0 * depth * _ramp(t, 0.5 * period)
        pull = 4.0 * amplitude * _ramp(t - 0.5 * period, period)
        return touching + np.array([pull, 0.0, -press])
    raise ValueError(f"motion is {motion!r}; allowed: {', '.join(MOTIONS)}")


def cut_polyline(t: float, contact=(0.0, 0.0, 0.0), amplitude: float = 0.02, period: float = 2.0, points: int = 8) -> np.ndarray:
    """The line the `cut` motion has traced on the surface by time t (slightly above it, so the
    swept cut surface starts outside the body)."""
    c = np.asarray(contact, float)
    x = np.linspace(-amplitude, -amplitude + 2.0 * amplitude * _ramp(t, period), points)
    return np.stack([c[0] + x, np.full(points, c[1]), np.full(points, c[2] + 0.001)], axis=1)
