"""Surface mesh -> visualization_msgs/Marker TRIANGLE_LIST (for RViz), and back for viewers.

TRIANGLE_LIST takes three `points` per triangle (vertices repeated, no index buffer), drawn in
one `color`, with an identity pose and unit scale; every other field is left empty.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker

from . import _arrays
from .cdr import CdrReader, CdrWriter
from .errors import AdapterError

__all__ = ["MarkerTriangles", "marker_cdr", "marker_msg", "marker_triangles_from_cdr", "marker_triangles_from_msg"]

DEFAULT_COLOR = (0.8, 0.8, 0.8, 1.0)
_IDENTITY_POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # position, orientation x, y, z, w
_UNIT_SCALE = (1.0, 1.0, 1.0)


class MarkerTriangles(NamedTuple):
    """What a viewer needs from a TRIANGLE_LIST Marker."""

    triangles: np.ndarray
    """Corner positions [m] in the marker's frame, float64 (k, 3, 3); pose and scale not applied."""
    color: np.ndarray
    """RGBA in [0, 1], float32 (4,)."""
    stamp: float
    """[s]"""
    frame_id: str
    ns: str
    marker_id: int


def _corners(vertices, faces) -> np.ndarray:
    V = _arrays.vertices(vertices)
    F = _arrays.faces(faces, len(V))
    return np.take(V, F.reshape(-1), axis=0)  # (3m, 3); take is ~4x faster than V[idx] here


def _color(color) -> np.ndarray:
    return _arrays.finite(_arrays.as_float_array(color, (4,), "color"), "color", float32=True).astype("<f4")


def marker_cdr(
    vertices, faces, *, color=DEFAULT_COLOR, stamp=0.0, frame_id: str = "", ns: str = "", marker_id: int = 0
) -> bytes:
    """Serialized Marker TRIANGLE_LIST (CDR_LE) of vertices [m] (n, 3) and faces (m, 3); color RGBA."""
    corners = _corners(vertices, faces)
    rgba = _color(color)
    sec, nsec = _arrays.stamp_parts(stamp)
    frame, name = _arrays.text(frame_id, "frame_id"), _arrays.text(ns, "ns")
    w = CdrWriter()
    w.scalar("i", sec)
    w.scalar("I", nsec)
    w.string(frame)
    w.string(name)
    w.scalar("i", _int32(marker_id))
    w.scalar("i", Marker.TRIANGLE_LIST)
    w.scalar("i", Marker.ADD)
    w.scalars("d", _IDENTITY_POSE)
    w.scalars("d", _UNIT_SCALE)
    w.array(rgba)
    w.scalar("i", 0)  # lifetime 0: forever
    w.scalar("I", 0)
    w.scalar("?", False)  # frame_locked
    w.sequence(corners.astype("<f8", copy=False))  # points
    w.scalar("I", 0)  # colors
    w.string(b"")  # texture_resource
    w.scalar("i", 0)  # texture.header.stamp
    w.scalar("I", 0)
    w.string(b"")  # texture.header.frame_id
    w.string(b"")  # texture.format
    w.scalar("I", 0)  # texture.data
    w.scalar("I", 0)  # uv_coordinates
    w.string(b"")  # text
    w.string(b"")  # mesh_resource
    w.string(b"")  # mesh_file.filename
    w.scalar("I", 0)  # mesh_file.data
    w.scalar("?", False)  # mesh_use_embedded_materials
    return w.getvalue()


def marker_msg(
    vertices, faces, *, color=DEFAULT_COLOR, stamp=0.0, frame_id: str = "", ns: str = "", marker_id: int = 0
) -> Marker:
    """Marker TRIANGLE_LIST object; one Point object per triangle corner, so slow for big meshes."""
    corners = _corners(vertices, faces)
    rgba = _color(color)
    msg = Marker()
    msg.header.stamp.sec, msg.header.stamp.nanosec = _arrays.stamp_parts(stamp)
    _arrays.text(frame_id, "frame_id")
    _arrays.text(ns, "ns")
    msg.header.frame_id, msg.ns, msg.id = frame_id, ns, _int32(marker_id)
    msg.type, msg.action = Marker.TRIANGLE_LIST, Marker.ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = rgba.tolist()
    msg.points = [Point(x=x, y=y, z=z) for x, y, z in corners.tolist()]
    return msg


def marker_triangles_from_cdr(data) -> MarkerTriangles:
    """The triangles, color and header of a serialized TRIANGLE_LIST Marker (trailing fields unread)."""
    r = CdrReader(data, "Marker")
    sec, nsec = r.scalar("i", "header.stamp.sec"), r.scalar("I", "header.stamp.nanosec")
    frame_id, ns = r.string("header.frame_id"), r.string("ns")
    marker_id, kind = r.scalar("i", "id"), r.scalar("i", "type")
    _check_type(kind)
    r.scalar("i", "action")
    r.scalars("d", 10, "pose and scale")
    color = r.array("<f4", (4,), "color").astype(np.float32)
    r.scalar("i", "lifetime.sec")
    r.scalar("I", "lifetime.nanosec")
    r.scalar("?", "frame_locked")
    points = r.sequence("<f8", (3,), "points")
    return MarkerTriangles(_triangles(points), color, sec + nsec * 1e-9, frame_id, ns, marker_id)


def marker_triangles_from_msg(msg: Marker) -> MarkerTriangles:
    """The triangles, color and header of a TRIANGLE_LIST Marker object."""
    _check_type(msg.type)
    points = np.array([(p.x, p.y, p.z) for p in msg.points], dtype=np.float64).reshape(-1, 3)
    c = msg.color
    color = np.array([c.r, c.g, c.b, c.a], dtype=np.float32)
    stamp = _arrays.stamp_seconds(msg.header.stamp)
    return MarkerTriangles(_triangles(points), color, stamp, msg.header.frame_id, msg.ns, msg.id)


def _triangles(points: np.ndarray) -> np.ndarray:
    if len(points) % 3:
        raise AdapterError(f"Marker TRIANGLE_LIST has {len(points)} points, not a multiple of 3")
    return points.astype(np.float64).reshape(-1, 3, 3)


def _check_type(kind: int) -> None:
    if kind != Marker.TRIANGLE_LIST:
        raise AdapterError(f"Marker type is {kind}; expected TRIANGLE_LIST ({Marker.TRIANGLE_LIST})")


def _int32(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not (-(2**31) <= value < 2**31):
        raise AdapterError(f"marker_id must be an int32, got {value!r}")
    return int(value)
