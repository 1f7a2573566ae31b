"""`gfem play SESSION.mcap`: publish a recorded session's input topics with their original timing,
so a bag stands in for the device (a live gfem_node then simulates it afresh).

Messages go out as the recorded CDR bytes (no decode, no re-encode), on the recorded topic names
with the recorded QoS reliability (best effort for the pose stream, as a device's driver). With
`restamp`, each message's header stamp is set to the player's clock as it goes out (like
`ros2 bag play` with a message-stamp override): a node refuses poses older than its
`max_stamp_age`, and a recorded session's stamps are minutes or days old.
"""

from __future__ import annotations

import importlib
import logging
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from gfem_ros.recording.reader import read_messages, summary

log = logging.getLogger("gfem")

INPUT_TOPICS = ("tool/measured_cp", "cut_line")
# Every instrument's inputs (gfem_ros/instruments.py): <name>/measured_cp, <name>/jaw/measured_js.
INPUT_SUFFIXES = ("/measured_cp", "/jaw/measured_js")


def message_class(type_name: str):
    """The rclpy class of "pkg/msg/Type" (rosidl_runtime_py's get_message is not in the wheels)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _is_input(topic: str) -> bool:
    if topic.startswith("/gfem/step/"):
        return False  # the step records are the replay's, not a device's
    return any(topic == t or topic.endswith("/" + t) for t in INPUT_TOPICS) or topic.endswith(INPUT_SUFFIXES)


def play(path, rate: float = 1.0, topics=None, progress: bool = True, restamp: bool = False) -> dict:
    """Publish the input topics of `path` (or `topics`) at `rate` times the original speed, with
    their recorded stamps or, with `restamp`, stamped now. Returns what was sent; `late_s`: how
    late the last published message went out against its schedule [s], `max_late_s` the worst."""
    if not rate > 0.0:
        raise ValueError(f"rate is {rate}; it must be > 0")
    wanted = (lambda t: t in topics) if topics else _is_input
    info = summary(path)
    rclpy.init()
    node = rclpy.create_node("gfem_player")
    publishers, classes, sent = {}, {}, 0
    for topic, meta in info["topics"].items():  # all up front, so discovery happens before playing
        if wanted(topic):
            reliability = ReliabilityPolicy.BEST_EFFORT if topic.endswith(INPUT_SUFFIXES) else ReliabilityPolicy.RELIABLE
            classes[topic] = message_class(meta["type"])
            publishers[topic] = node.create_publisher(classes[topic], topic, QoSProfile(depth=100, reliability=reliability))
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in publishers.values()):
        time.sleep(0.05)  # a subscriber that shows up later still gets the rest of the session
    time.sleep(0.2)
    try:
        start_wall, start_log, last_report = None, None, time.monotonic()
        late = max_late = 0.0
        for topic, type_name, log_ns, data in read_messages(path):
            if not wanted(topic):
                continue  # skipped messages have no schedule: they set neither start nor lateness
            if start_wall is None:
                start_wall, start_log = time.monotonic(), log_ns
            due = start_wall + (log_ns - start_log) * 1e-9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if restamp:
                data = _restamped(data, classes[topic], node.get_clock().now().to_msg())
            publishers[topic].publish(data)
            late = time.monotonic() - due
            max_late = max(max_late, late)
            sent += 1
            if progress and time.monotonic() - last_report > 2.0:
                log.info("play: %d messages, %.1f s of the session", sent, (log_ns - start_log) * 1e-9)
                last_report = time.monotonic()
        return {"session": str(path), "messages": sent, "topics": sorted(publishers), "late_s": late, "max_late_s": max_late,
                "restamped": restamp, "session_messages": info["message_count"]}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _restamped(data: bytes, msg_class, stamp) -> bytes:
    """`data` with its header stamp replaced (messages without a header go out unchanged)."""
    msg = deserialize_message(data, msg_class)
    if not hasattr(msg, "header"):
        return data
    msg.header.stamp = stamp
    return serialize_message(msg)
