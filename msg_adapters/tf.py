"""tf2_msgs/TFMessage as CDR bytes: the transforms RViz, Foxglove and Rerun place frames with.

Bytes, not an rclpy message: the pinned Jazzy wheels have no tf2_msgs (nor tf2_ros), so a message
class exists only where tools/build_tf2_msgs.py built one; the layout is TFMessage's (a sequence of
geometry_msgs/TransformStamped), and the node publishes these bytes as they are where it can.
"""

from __future__ import annotations

from . import _arrays
from .cdr import CdrReader, CdrWriter
from .geometry import pose_is_valid
from .errors import AdapterError

__all__ = ["tf_message_cdr", "tf_message_from_cdr"]


def tf_message_cdr(transforms, stamp=0.0) -> bytes:
    """Serialized TFMessage (CDR_LE) of `transforms`: (parent frame, child frame, translation [m]
    (3,), unit quaternion (x, y, z, w)) each, all stamped `stamp` ([s] or a Time)."""
    sec, nsec = _arrays.stamp_parts(stamp)
    w = CdrWriter()
    w.scalar("I", len(transforms))
    for parent, child, translation, rotation in transforms:
        ok, reason = pose_is_valid(translation, rotation)
        if not ok:
            raise AdapterError(f"transform {parent!r} -> {child!r}: {reason}")
        w.scalar("i", sec)
        w.scalar("I", nsec)
        w.string(_arrays.text(parent, "parent frame"))
        w.string(_arrays.text(child, "child frame"))
        w.scalars("d", [float(v) for v in translation])
        w.scalars("d", [float(v) for v in rotation])
    return w.getvalue()


def tf_message_from_cdr(data) -> list[tuple[str, str, tuple, tuple, float]]:
    """(parent, child, translation (3,), rotation (4,), stamp [s]) of each transform of a TFMessage."""
    r = CdrReader(data, "TFMessage")
    out = []
    for _ in range(r.scalar("I", "transforms")):
        sec, nsec = r.scalar("i", "sec"), r.scalar("I", "nanosec")
        parent, child = r.string("frame_id"), r.string("child_frame_id")
        translation = tuple(r.scalar("d", "translation") for _ in range(3))
        rotation = tuple(r.scalar("d", "rotation") for _ in range(4))
        out.append((parent, child, translation, rotation, sec + 1e-9 * nsec))
    return out
