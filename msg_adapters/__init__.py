"""msg_adapters: pure, vectorised conversions between ROS 2 messages and numpy arrays.

No Node and no rclpy.init here: these functions are used by the node, the recorder and the
tests alike. (The adapters themselves arrive with the node; see the README's roadmap.)
"""

__all__: list[str] = []
