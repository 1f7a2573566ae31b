"""Tool pose, contact wrench and cut-line adapters (geometry_msgs), object path both ways.

These messages are small (one per haptic tick), so building rclpy objects is cheap here.
The adapters pass values through unchecked where the node owns the policy (a non-unit
quaternion, a NaN force); `pose_is_valid` is the check the node runs on incoming poses.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, WrenchStamped

from . import _arrays
from ._arrays import as_float_array, stamp_parts, stamp_seconds, text

__all__ = [
    "polygon_stamped_msg",
    "polyline_from_msg",
    "pose_from_msg",
    "pose_is_valid",
    "pose_stamped_msg",
    "wrench_from_msg",
    "wrench_stamped_msg",
]


def _header(header, stamp, frame_id) -> None:
    header.stamp.sec, header.stamp.nanosec = stamp_parts(stamp)
    text(frame_id, "frame_id")
    header.frame_id = frame_id


def pose_stamped_msg(position, quaternion, stamp=0.0, frame_id: str = "") -> PoseStamped:
    """PoseStamped from position [m] (3,) and quaternion (4,) as x, y, z, w; stamp in [s] or a Time."""
    p = as_float_array(position, (3,), "position")
    q = as_float_array(quaternion, (4,), "quaternion")
    msg = PoseStamped()
    _header(msg.header, stamp, frame_id)
    pos, ori = msg.pose.position, msg.pose.orientation
    pos.x, pos.y, pos.z = p.tolist()
    ori.x, ori.y, ori.z, ori.w = q.tolist()
    return msg


def pose_from_msg(msg: PoseStamped) -> tuple[np.ndarray, np.ndarray, float, str]:
    """(position [m] (3,), quaternion (4,) x, y, z, w, stamp [s], frame_id) of a PoseStamped."""
    p, q = msg.pose.position, msg.pose.orientation
    return (
        np.array([p.x, p.y, p.z]),
        np.array([q.x, q.y, q.z, q.w]),
        stamp_seconds(msg.header.stamp),
        msg.header.frame_id,
    )


def pose_is_valid(position, quaternion, tol: float = 1e-3) -> tuple[bool, str]:
    """(ok, reason): shapes (3,) and (4,), all finite, and | |q| - 1 | <= tol. reason is "" if ok."""
    try:
        p = as_float_array(position, (3,), "position")
        q = as_float_array(quaternion, (4,), "quaternion")
    except ValueError as exc:
        return False, str(exc)
    if not np.isfinite(p).all():
        return False, f"position is not finite: {p.tolist()}"
    if not np.isfinite(q).all():
        return False, f"quaternion is not finite: {q.tolist()}"
    norm = float(np.linalg.norm(q))
    if norm == 0.0:
        return False, "quaternion is zero"
    if abs(norm - 1.0) > tol:
        return False, f"quaternion norm {norm:.6g} is not within {tol:g} of 1"
    return True, ""


def wrench_stamped_msg(force, torque, stamp=0.0, frame_id: str = "") -> WrenchStamped:
    """WrenchStamped from force [N] (3,) and torque [N m] (3,); stamp in [s] or a Time."""
    f = as_float_array(force, (3,), "force")
    t = as_float_array(torque, (3,), "torque")
    msg = WrenchStamped()
    _header(msg.header, stamp, frame_id)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = f.tolist()
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = t.tolist()
    return msg


def wrench_from_msg(msg: WrenchStamped) -> tuple[np.ndarray, np.ndarray, float, str]:
    """(force [N] (3,), torque [N m] (3,), stamp [s], frame_id) of a WrenchStamped."""
    f, t = msg.wrench.force, msg.wrench.torque
    return (
        np.array([f.x, f.y, f.z]),
        np.array([t.x, t.y, t.z]),
        stamp_seconds(msg.header.stamp),
        msg.header.frame_id,
    )


def polygon_stamped_msg(points, stamp=0.0, frame_id: str = "") -> PolygonStamped:
    """PolygonStamped (float32 Point32s) from a polyline [m] (N, 3); points must be finite."""
    pts = _arrays.finite(as_float_array(points, (None, 3), "points"), "points", float32=True)
    msg = PolygonStamped()
    _header(msg.header, stamp, frame_id)
    msg.polygon.points = [Point32(x=x, y=y, z=z) for x, y, z in pts.astype(np.float32).tolist()]
    return msg


def polyline_from_msg(msg: PolygonStamped) -> tuple[np.ndarray, str]:
    """(polyline [m] float64 (N, 3), frame_id) of a PolygonStamped, values as received."""
    pts = msg.polygon.points
    out = np.array([(p.x, p.y, p.z) for p in pts], dtype=np.float64).reshape(len(pts), 3)
    return out, msg.header.frame_id
