"""Instruments: what a user holds (a probe, a blade, a grasper), as the rigid tools the step sees.

An instrument has a name (its topics are `<name>/...`), a pose (position p, rotation R: x_world =
p + R x_instrument) and a shape. A sphere, capsule or blade is one tool (fem/contact.py) at the
instrument's pose. A grasper is two jaws hinged at the instrument origin, each a capsule of
`jaw_length` [m] and the tool's `radius`, lying along the instrument's +x axis and opened
symmetrically in its x-z plane by the jaw angle theta [rad] (CRTK's jaw position: the angle
between the jaws; 0 closed):

    jaw s (s = +1, -1): from the hinge along d_s = (cos(theta/2), 0, s sin(theta/2))

Tissue between closing jaws is held by the contact's friction alone (stick while the tangential
load stays below mu times the squeeze, slip beyond); opening the jaws releases it. The
instrument's wrench is the sum of its tools' wrenches, torque about the instrument origin: the
tissue's pull on both jaws included.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gfem_sim.errors import GfemError
from gfem_sim.fem.contact import quaternion_to_matrix, Tool, TOOL_SHAPES

__all__ = ["INSTRUMENT_SHAPES", "Instrument", "check_instrument_name", "combine_wrenches", "quaternion_multiply"]

INSTRUMENT_SHAPES = (*TOOL_SHAPES, "grasper")


def quaternion_multiply(a, b) -> np.ndarray:
    """a * b of unit quaternions (x, y, z, w): the rotation b, then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def check_instrument_name(name) -> None:
    """GfemError unless `name` can be a topic namespace and a parameter prefix."""
    if not isinstance(name, str) or not name or not all(c.isascii() and (c.isalnum() or c == "_") for c in name) \
            or name[0].isdigit():
        raise GfemError(f"instrument name {name!r}: letters, digits and _, not starting with a digit "
                        "(it becomes a topic namespace and a parameter prefix)")


@dataclass(frozen=True)
class Instrument:
    """A named instrument. tool: its rigid tool (grasper: the jaws' capsule: radius, stiffness,
    smoothing, friction), at the pose the instrument is parked at; jaw_length [m] and
    max_jaw_angle [rad]: a grasper's jaws (ignored otherwise)."""

    name: str
    shape: str
    tool: Tool
    jaw_length: float = 0.02
    max_jaw_angle: float = 1.0

    def __post_init__(self):
        check_instrument_name(self.name)
        if self.shape not in INSTRUMENT_SHAPES:
            raise GfemError(f"instrument {self.name}: shape is {self.shape!r}; allowed: {', '.join(INSTRUMENT_SHAPES)}")
        if self.shape == "grasper":
            if not (np.isfinite(self.jaw_length) and self.jaw_length > 0):
                raise GfemError(f"instrument {self.name}: jaw_length is {self.jaw_length} m; it must be > 0")
            if not (np.isfinite(self.max_jaw_angle) and 0 < self.max_jaw_angle < np.pi):
                raise GfemError(f"instrument {self.name}: max_jaw_angle is {self.max_jaw_angle} rad; allowed (0, pi)")

    @property
    def grasper(self) -> bool:
        return self.shape == "grasper"

    @property
    def position(self) -> np.ndarray:
        return self.tool.position

    @property
    def orientation(self) -> np.ndarray:
        return self.tool.orientation

    def check_jaw(self, angle) -> float:
        """The jaw angle [rad] as a float; GfemError naming the instrument if it is no grasper or
        the angle is outside [0, max_jaw_angle]."""
        if not self.grasper:
            raise GfemError(f"instrument {self.name} is a {self.shape}: only a grasper has a jaw")
        a = float(angle)
        if not (np.isfinite(a) and 0.0 <= a <= self.max_jaw_angle):
            raise GfemError(f"instrument {self.name}: jaw angle is {a} rad; allowed 0 (closed) to max_jaw_angle "
                            f"{self.max_jaw_angle:g}")
        return a

    def tools(self, position, orientation, jaw: float | None = None) -> list[Tool]:
        """The rigid tools of this instrument at pose (position [m], unit quaternion (x, y, z, w))
        and, for a grasper, jaw angle [rad] (None: fully open)."""
        p = np.asarray(position, float)
        q = np.asarray(orientation, float)
        if not self.grasper:
            return [replace(self.tool, position=p, orientation=q)]
        theta = self.max_jaw_angle if jaw is None else jaw
        R = quaternion_to_matrix(q)
        half = 0.5 * self.jaw_length
        jaws = []
        for s in (1.0, -1.0):
            d = np.array([np.cos(0.5 * theta), 0.0, s * np.sin(0.5 * theta)])
            phi = -s * 0.5 * theta  # about the instrument's y axis: x -> d
            turn = np.array([0.0, np.sin(0.5 * phi), 0.0, np.cos(0.5 * phi)])
            jaws.append(replace(self.tool, shape="capsule", half_length=half, position=p + R @ (half * d),
                                orientation=quaternion_multiply(q, turn)))
        return jaws


def combine_wrenches(force, torque, tools, origin) -> tuple[np.ndarray, np.ndarray]:
    """One instrument's wrench from its tools' (force (k, 3) [N], torque (k, 3) [N m] about each
    tool's origin): the sum of the forces, and of the torques moved to `origin` [m]."""
    f = np.asarray(force, float).reshape(-1, 3)
    t = np.asarray(torque, float).reshape(-1, 3)
    lever = np.array([tool.position for tool in tools]) - np.asarray(origin, float)
    return f.sum(axis=0), (t + np.cross(lever, f)).sum(axis=0)
