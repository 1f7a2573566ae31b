"""Surface points <-> sensor_msgs/PointCloud2 (x, y, z FLOAT32, dense, one row)."""

from __future__ import annotations

import array

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from . import _arrays
from .cdr import CdrReader, CdrWriter
from .errors import AdapterError

__all__ = ["pointcloud2_cdr", "pointcloud2_msg", "pointcloud2_points"]

_FIELDS = (("x", 0), ("y", 4), ("z", 8))
_POINT_STEP = 12
_FLOAT_TYPES = {PointField.FLOAT32: "f4", PointField.FLOAT64: "f8"}


def pointcloud2_cdr(vertices, stamp=0.0, frame_id: str = "") -> bytes:
    """Serialized PointCloud2 (CDR_LE) of vertices [m] (n, 3), stored as float32; stamp in [s] or a Time."""
    V = _arrays.vertices(vertices, float32=True)
    sec, nsec = _arrays.stamp_parts(stamp)
    w = CdrWriter()
    w.scalar("i", sec)
    w.scalar("I", nsec)
    w.string(_arrays.text(frame_id, "frame_id"))
    w.scalar("I", 1)  # height
    w.scalar("I", len(V))  # width
    w.scalar("I", len(_FIELDS))
    for name, offset in _FIELDS:
        w.string(name.encode())
        w.scalar("I", offset)
        w.scalar("B", PointField.FLOAT32)
        w.scalar("I", 1)
    w.scalar("?", False)  # is_bigendian
    w.scalar("I", _POINT_STEP)
    w.scalar("I", _POINT_STEP * len(V))  # row_step
    w.sequence(V.astype("<f4").reshape(-1).view(np.uint8))
    w.scalar("?", True)  # is_dense: every point was checked finite
    return w.getvalue()


def pointcloud2_msg(vertices, stamp=0.0, frame_id: str = "") -> PointCloud2:
    """PointCloud2 object of vertices [m] (n, 3), stored as float32; `data` is filled in one copy."""
    V = _arrays.vertices(vertices, float32=True)
    msg = PointCloud2()
    msg.header.stamp.sec, msg.header.stamp.nanosec = _arrays.stamp_parts(stamp)
    _arrays.text(frame_id, "frame_id")
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, len(V)
    msg.fields = [PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1) for n, o in _FIELDS]
    msg.is_bigendian = False
    msg.point_step, msg.row_step = _POINT_STEP, _POINT_STEP * len(V)
    msg.data = array.array("B", V.astype("<f4").tobytes())
    msg.is_dense = True
    return msg


def pointcloud2_points(cloud) -> np.ndarray:
    """x, y, z [m] as float64 (height * width, 3) of a PointCloud2 object or its CDR bytes.

    Any layout is read: x, y, z FLOAT32 or FLOAT64 at any offsets, padded rows, big-endian.
    Invalid points (is_dense false) come back as stored, NaN included.
    """
    if isinstance(cloud, PointCloud2):
        layout = (
            cloud.height, cloud.width, [(f.name, f.offset, f.datatype) for f in cloud.fields],
            cloud.is_bigendian, cloud.point_step, cloud.row_step, memoryview(cloud.data).cast("B"),
        )
    else:
        layout = _layout_from_cdr(cloud)
    return _xyz(*layout)


def _layout_from_cdr(data):
    r = CdrReader(data, "PointCloud2")
    r.scalar("i", "header.stamp.sec")
    r.scalar("I", "header.stamp.nanosec")
    r.string("header.frame_id")
    height, width = r.scalar("I", "height"), r.scalar("I", "width")
    count = r.scalar("I", "fields")
    if 13 * count > r.remaining:  # a field takes at least 13 bytes: reject absurd counts early
        raise AdapterError(f"PointCloud2 declares {count} fields in {r.remaining} bytes")
    fields = []
    for i in range(count):
        name = r.string(f"fields[{i}].name")
        offset, datatype = r.scalar("I", "offset"), r.scalar("B", "datatype")
        r.scalar("I", "count")
        fields.append((name, offset, datatype))
    big = r.scalar("?", "is_bigendian")
    point_step, row_step = r.scalar("I", "point_step"), r.scalar("I", "row_step")
    payload = r.sequence_view("data")
    r.scalar("?", "is_dense")
    return height, width, fields, big, point_step, row_step, payload


def _xyz(height, width, fields, big, point_step, row_step, data) -> np.ndarray:
    found = {}
    for name, offset, datatype in fields:
        if name in ("x", "y", "z") and name not in found:
            if datatype not in _FLOAT_TYPES:
                raise AdapterError(f"PointCloud2 field {name!r} has datatype {datatype}; FLOAT32 or FLOAT64 expected")
            found[name] = (offset, np.dtype((">" if big else "<") + _FLOAT_TYPES[datatype]))
    missing = [c for c in "xyz" if c not in found]
    if missing:
        raise AdapterError(f"PointCloud2 has no field(s) {missing}; fields are {[f[0] for f in fields]}")
    if height * width == 0:
        return np.empty((0, 3), dtype=np.float64)
    for c, (offset, dtype) in found.items():  # every check before anything is allocated
        last = (height - 1) * row_step + (width - 1) * point_step + offset + dtype.itemsize
        if offset + dtype.itemsize > point_step or last > len(data) or (height > 1 and row_step < width * point_step):
            raise AdapterError(
                f"PointCloud2 layout does not fit its data: field {c!r} at offset {offset}, "
                f"point_step {point_step}, row_step {row_step}, {height}x{width} points, {len(data)} bytes"
            )
    out = np.empty((height * width, 3), dtype=np.float64)
    for k, c in enumerate("xyz"):
        offset, dtype = found[c]
        column = np.ndarray((height, width), dtype=dtype, buffer=data, offset=offset, strides=(row_step, point_step))
        out[:, k] = column.reshape(-1)
    return out
