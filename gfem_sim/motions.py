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


# -- two arms: grasp and retract with one, cut with the other ---------------------------------
TWO_ARM_MOTIONS = ("two_arm",)
POINT_DOWN = np.array([0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)])
"""A grasper pointing down (its x axis along -z), its jaws opening along world x."""
BLADE_ALONG_Y = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
"""A blade's edge (its x axis) along world y, the direction it cuts in."""


def two_arm(t: float, contact=(0.0, 0.0, 0.0), jaw_length: float = 0.02, open_jaw: float = 0.8, closed_jaw: float = 0.2,
            depth: float = 0.002, retract: float = 0.005, amplitude: float = 0.02, period: float = 2.0) -> dict:
    """Both arms at time t [s]: {"grasper": (position, quaternion, jaw angle), "blade": (position,
    quaternion)}. The grasper, pointing down with its jaws open, sets their tips `depth` into
    the surface 5 mm to the -x side of `contact` (first quarter period), closes them on the
    tissue between (second quarter), then lifts and pulls it `retract` up and towards -x (second
    half): a retraction. The blade, a period later, its edge `depth` in at +5 mm in x, slides
    from -amplitude/2 to +amplitude/2 along y beside the held fold over one period (the cut is
    `two_arm_cut_polyline`), then lifts clear."""
    c = np.asarray(contact, float)
    reach = jaw_length * np.cos(0.5 * open_jaw)  # hinge to tips, along the instrument's axis
    close = _ramp(t - 0.25 * period, 0.25 * period)
    pull = _ramp(t - 0.5 * period, 0.5 * period)
    press = _ramp(t, 0.25 * period)
    hinge = c + np.array([-0.005 - retract * pull, 0.0, reach + 0.005 - (0.005 + depth) * press + retract * pull])
    jaw = open_jaw + (closed_jaw - open_jaw) * close
    s = _ramp(t - period, period)
    lift = _ramp(t - 2.0 * period, 0.25 * period)
    blade = c + np.array([0.005, -0.5 * amplitude + amplitude * s, 0.005 - (0.005 + depth) * _ramp(t - 0.5 * period, 0.5 * period)
                          + 0.01 * lift])
    return {"grasper": (hinge, POINT_DOWN, float(jaw)), "blade": (blade, BLADE_ALONG_Y)}


def two_arm_cut_polyline(contact=(0.0, 0.0, 0.0), amplitude: float = 0.02, points: int = 8) -> np.ndarray:
    """The line the blade of `two_arm` traces on the surface (slightly above it, so the swept cut
    surface starts outside the body); sent when the blade has gone along it."""
    c = np.asarray(contact, float)
    y = np.linspace(-0.5 * amplitude, 0.5 * amplitude, points)
    return np.stack([np.full(points, c[0] + 0.005), c[1] + y, np.full(points, c[2] + 0.001)], axis=1)
