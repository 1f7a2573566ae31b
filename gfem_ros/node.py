"""gfem_node: steps a gfem_sim scene at a fixed rate and reports on /diagnostics.

A thin node (parameters, a timer, one publisher); the physics stays in gfem_sim. The teleop
input, wrench and mesh topics arrive with the node issue.

    gfem_node --ros-args -p scene:=hanging_sphere -p rate_hz:=100.0
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

import gfem_sim


class GfemNode(Node):
    def __init__(self):
        super().__init__("gfem")
        self.declare_parameter("scene", "hanging_sphere", ParameterDescriptor(description="built-in scene or YAML path"))
        self.declare_parameter("device", "cpu", ParameterDescriptor(description="cpu, cuda or cuda:N"))
        self.declare_parameter("resolution", "5k", ParameterDescriptor(description="5k, 35k, 160k or a tet count"))
        self.declare_parameter(
            "rate_hz", 100.0,
            ParameterDescriptor(description="simulation rate", floating_point_range=[FloatingPointRange(from_value=1.0, to_value=2000.0)]),
        )
        scene_name = self.get_parameter("scene").value
        resolution = self.get_parameter("resolution").value
        resolution = int(resolution) if str(resolution).isdigit() else resolution
        device = gfem_sim.init(self.get_parameter("device").value)
        self.scene = gfem_sim.load_scene(scene_name, resolution=resolution)
        self.model = self.scene.build_model(device)
        self.solver = self.scene.make_solver(self.model)
        self.state, self.next_state = gfem_sim.State(self.model), gfem_sim.State(self.model)
        self.control = gfem_sim.Control(self.model)
        self.rate_hz = float(self.get_parameter("rate_hz").value)
        self.step_times = []
        self.steps = 0
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.timer = self.create_timer(1.0 / self.rate_hz, self.on_step)
        self.create_timer(1.0, self.on_diagnostics)
        self.get_logger().info(f"scene {self.scene.name}: {self.model.tet_count} tets on {device}, {self.rate_hz} Hz")

    def on_step(self):
        t = time.perf_counter()
        self.solver.step(self.state, self.next_state, self.control, 1.0 / self.rate_hz)
        self.state, self.next_state = self.next_state, self.state
        self.step_times.append(time.perf_counter() - t)
        self.steps += 1

    def on_diagnostics(self):
        times = np.array(self.step_times[-1000:]) if self.step_times else np.zeros(1)
        status = DiagnosticStatus(name="gfem: simulation", hardware_id=str(self.model.device), message="running")
        deadline = 1.0 / self.rate_hz
        status.level = DiagnosticStatus.OK if np.median(times) < deadline else DiagnosticStatus.WARN
        status.values = [
            KeyValue(key="steps", value=str(self.steps)),
            KeyValue(key="step_ms_median", value=f"{1e3 * np.median(times):.3f}"),
            KeyValue(key="deadline_misses", value=str(int(np.sum(times > deadline)))),
        ]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics.publish(msg)


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = GfemNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
