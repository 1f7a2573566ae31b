"""The node's topics and services: one table of name, type and QoS (each QoS with its reason).

Names are relative (remappable) except /diagnostics; the node, the recorder, the player and the
tests read them from here.
"""

from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseStamped, WrenchStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from shape_msgs.msg import Mesh
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

__all__ = ["ANCHOR", "ANCHOR_QOS", "CUT_LINE", "CUT_QOS", "DIAGNOSTICS", "JAW", "JAW_QOS", "LOCAL_MODEL", "LOCAL_MODEL_QOS",
           "MESH_QOS", "POSE", "POSE_QOS", "SURFACE_MARKER", "SURFACE_MESH", "SURFACE_POINTS", "TF", "TF_QOS", "TF_TYPE",
           "Topic", "WRENCH", "WRENCH_DEPTH", "tf_message_class"]

# The device may publish best-effort or reliable: a best-effort reader accepts both; depth 1
# because only the latest pose matters.
POSE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
# Every cut line counts (unlike poses): a deep history, so a burst is queued, not overwritten.
CUT_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Late joiners (RViz, a recorder) get the current topology at once.
MESH_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# tf2_ros's dynamic broadcaster QoS (reliable, volatile, depth 100), as `ros2 bag` records /tf.
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Only the latest local contact model matters (the renderer crosses over to it); reliable so that
# a best-effort or a reliable renderer may subscribe.
LOCAL_MODEL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Anchor requests all count (pin, move, release), like cut lines.
ANCHOR_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# A jaw angle is a state like a pose (CRTK measured_js): only the latest matters.
JAW_QOS = POSE_QOS
WRENCH_DEPTH = 10


@dataclass(frozen=True)
class Topic:
    name: str
    type: type
    qos: QoSProfile | int
    """A profile, or a history depth (reliable, volatile)."""
    recorded: bool = True
    """Whether a session records it (the RViz marker is not: the surface is in surface_points)."""


# The default instrument's (gfem_ros/instruments.py: every instrument <name> has <name>/...).
POSE = Topic("tool/measured_cp", PoseStamped, POSE_QOS)
JAW = Topic("tool/jaw/measured_js", JointState, JAW_QOS)
CUT_LINE = Topic("cut_line", PolygonStamped, CUT_QOS)
ANCHOR = Topic("anchor", Marker, ANCHOR_QOS)
WRENCH = Topic("tool/contact_wrench", WrenchStamped, WRENCH_DEPTH)
# Each step's local contact model (msg_adapters.local_model: a documented Float64MultiArray
# layout), for a renderer on another host (gfem_haptics); not recorded (the steps are).
LOCAL_MODEL = Topic("tool/local_model", Float64MultiArray, LOCAL_MODEL_QOS, recorded=False)
SURFACE_MESH = Topic("surface_mesh", Mesh, MESH_QOS)
SURFACE_POINTS = Topic("surface_points", PointCloud2, 2)
SURFACE_MARKER = Topic("surface_marker", Marker, 2, recorded=False)
DIAGNOSTICS = Topic("/diagnostics", DiagnosticArray, 10)
# world_frame -> tool_frame at each accepted pose: broadcast (TF_QOS) and recorded in sessions.
# A name and type, not a Topic: Jazzy has no tf2_msgs wheel, so the class exists only where
# tools/build_tf2_msgs.py built it into the venv (`make venv` does); without it the node still
# records /tf (its .msg ships with gfem_ros) but does not broadcast it.
TF = "/tf"
TF_TYPE = "tf2_msgs/msg/TFMessage"


def tf_message_class():
    """tf2_msgs.msg.TFMessage, or None where tf2_msgs is not built (see TF)."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage
