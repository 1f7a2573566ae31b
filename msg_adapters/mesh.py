"""Surface mesh <-> shape_msgs/Mesh: direct CDR bytes (fast) and rclpy objects (convenient).

Mesh has no header: `triangles` (MeshTriangle[], each uint32[3]) then `vertices` (Point[]).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from shape_msgs.msg import Mesh, MeshTriangle

from . import _arrays
from .cdr import CdrReader, CdrWriter
from .errors import AdapterError

__all__ = ["mesh_cdr", "mesh_from_cdr", "mesh_from_msg", "mesh_msg"]


def mesh_cdr(vertices, faces) -> bytes:
    """Serialized shape_msgs/Mesh (CDR_LE) from vertices [m] (n, 3) float and faces (m, 3) int."""
    V = _arrays.vertices(vertices)
    F = _arrays.faces(faces, len(V))
    w = CdrWriter()
    w.sequence(F.astype("<u4"))
    w.sequence(V.astype("<f8", copy=False))
    return w.getvalue()


def mesh_from_cdr(data) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [m] float64 (n, 3), faces int64 (m, 3)) of a serialized shape_msgs/Mesh."""
    r = CdrReader(data, "Mesh")
    F = r.sequence("<u4", (3,), "triangles").astype(np.int64)
    V = r.sequence("<f8", (3,), "vertices").astype(np.float64)
    _check_indices(F, len(V))
    return V, F


def mesh_msg(vertices, faces) -> Mesh:
    """shape_msgs/Mesh object; one Python object per vertex and triangle, so slow for big meshes."""
    V = _arrays.vertices(vertices)
    F = _arrays.faces(faces, len(V)).astype(np.uint32)
    msg = Mesh()
    msg.vertices = [Point(x=x, y=y, z=z) for x, y, z in V.tolist()]
    msg.triangles = [MeshTriangle(vertex_indices=row) for row in F]
    return msg


def mesh_from_msg(msg: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [m] float64 (n, 3), faces int64 (m, 3)) of a shape_msgs/Mesh object."""
    V = np.array([(p.x, p.y, p.z) for p in msg.vertices], dtype=np.float64).reshape(-1, 3)
    F = np.array([t.vertex_indices for t in msg.triangles], dtype=np.int64).reshape(-1, 3)
    _check_indices(F, len(V))
    return V, F


def _check_indices(F: np.ndarray, vertex_count: int) -> None:
    if F.size and int(F.max()) >= vertex_count:
        raise AdapterError(f"Mesh triangles index vertex {int(F.max())}, but there are {vertex_count} vertices")
