"""msg_adapters: pure, vectorised conversions between ROS 2 messages and numpy arrays.

No Node and no rclpy.init here: these functions are used by the node, the recorder and the
tests alike. Naming: `*_msg` builds an rclpy message object, `*_cdr` builds its serialized
CDR bytes directly (for `Publisher.publish(bytes)` and MCAP; see `cdr.py` for why), and
`*_from_msg` / `*_from_cdr` decode back to numpy. Units are SI: positions [m], force [N],
torque [N m], stamps [s] (or a builtin_interfaces/Time). Bad input raises `AdapterError`,
a `ValueError` that names the argument.
"""

from .errors import AdapterError
from .geometry import (
    polygon_stamped_msg,
    polyline_from_msg,
    pose_from_msg,
    pose_is_valid,
    pose_stamped_msg,
    wrench_from_msg,
    wrench_stamped_msg,
)
from .joint_state import jaw_from_msg, jaw_state_msg
from .local_model import local_model_from_msg, local_model_from_vector, local_model_msg, local_model_vector
from .marker import MarkerTriangles, marker_cdr, marker_msg, marker_triangles_from_cdr, marker_triangles_from_msg
from .mesh import mesh_cdr, mesh_from_cdr, mesh_from_msg, mesh_msg
from .pointcloud import pointcloud2_cdr, pointcloud2_msg, pointcloud2_points
from .tf import tf_message_cdr, tf_message_from_cdr

__all__ = [
    "AdapterError",
    "jaw_from_msg",
    "jaw_state_msg",
    "MarkerTriangles",
    "local_model_from_msg",
    "local_model_from_vector",
    "local_model_msg",
    "local_model_vector",
    "marker_cdr",
    "marker_msg",
    "marker_triangles_from_cdr",
    "marker_triangles_from_msg",
    "mesh_cdr",
    "mesh_from_cdr",
    "mesh_from_msg",
    "mesh_msg",
    "pointcloud2_cdr",
    "pointcloud2_msg",
    "pointcloud2_points",
    "polygon_stamped_msg",
    "polyline_from_msg",
    "pose_from_msg",
    "pose_is_valid",
    "pose_stamped_msg",
    "tf_message_cdr",
    "tf_message_from_cdr",
    "wrench_from_msg",
    "wrench_stamped_msg",
]
