"""Sessions as `ros2 bag record` writes them: metadata (definitions, QoS, bag YAML), writer (the
crash-safe MCAP recorder), reader (also of truncated files), session (what the node records and
its replay), player (a session as a live device)."""

from gfem_ros.recording.reader import read_messages, read_metadata, summary
from gfem_ros.recording.writer import LIBRARY, ROSBAG2_LIBRARY, McapRecorder, RecordingError
from gfem_ros.recording.metadata import message_definition, qos_profiles_yaml, type_hash

__all__ = ["LIBRARY", "ROSBAG2_LIBRARY", "McapRecorder", "RecordingError", "message_definition", "qos_profiles_yaml",
           "read_messages", "read_metadata", "summary", "type_hash"]
