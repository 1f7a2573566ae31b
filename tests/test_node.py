"""gfem_node over the real middleware (rclpy + Fast DDS from the pinned wheels)."""

import os
import subprocess
import sys
import time

import pytest


@pytest.fixture
def ros_env(monkeypatch):
    domain = str(100 + os.getpid() % 100)  # a domain of its own for each test run
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    return dict(os.environ)


def test_node_publishes_diagnostics(ros_env):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    node_proc = subprocess.Popen(
        [sys.executable, "-m", "gfem_ros.node", "--ros-args", "-p", "scene:=cantilever", "-p", "rate_hz:=50.0"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    rclpy.init()
    try:
        listener = rclpy.create_node("gfem_test_listener")
        received = []
        listener.create_subscription(DiagnosticArray, "/diagnostics", received.append, 10)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(received) < 2:
            rclpy.spin_once(listener, timeout_sec=0.2)
            assert node_proc.poll() is None, node_proc.stdout.read()
        assert len(received) >= 2, "no /diagnostics from gfem_node"
        values = {kv.key: kv.value for kv in received[-1].status[0].values}
        assert int(values["steps"]) > 0 and float(values["step_ms_median"]) > 0
        listener.destroy_node()
    finally:
        rclpy.try_shutdown()
        node_proc.terminate()
        node_proc.wait(timeout=20)
