"""gfem_haptics: the haptic renderer beside the device, fed by the simulation over the network.

    gfem_node --ros-args -p haptic_renderer:=remote          # the simulation host
    gfem_haptics --ros-args -p max_force:=5.0                # the device's host

Subscribes to the simulation's `tool/local_model` (msg_adapters.local_model: each step's wrench,
its derivative and the pose it was taken at) and to the device's `tool/measured_cp`, and renders
`tool/contact_wrench` at `haptic_rate_hz` locally, so the network's latency and jitter delay only
the model (by one step, as the simulation already does), never the 1 kHz loop. The multirate
scheme of local linear models: the rendering is gfem_ros.haptics.renderer's, the same as the
node's own. Parameters: the node's that concern the renderer (`haptic_rate_hz`, `max_force`,
`force_scale`, `tool_frame`, `pose_scale`, `pose_offset`, `pose_frame`, `workspace_margin`,
`max_pose_jump`, `max_stamp_lead`, `max_stamp_age`, `haptic_priority`; same defaults, see
gfem_ros.parameters);
the workspace for the pose checks comes with the model. No model for 0.5 s (the simulation
stopped, or the link): the force fades to zero, and ramps back in with the next model.
"""

from __future__ import annotations

import sys

from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from gfem_ros import parameters, topics
from gfem_ros.haptics.renderer import SETTINGS, HapticRenderer, renderer_settings
from gfem_ros.realtime import raise_priority
from gfem_sim import logs
import msg_adapters as adapt

__all__ = ["RemoteRenderer", "main"]

# Best effort: over a lossy link a lost model is replaced by the next step's, never re-sent late.
MODEL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)


class RemoteRenderer(HapticRenderer):
    def __init__(self, name: str = "gfem_haptics", **kwargs):
        defaults = {k: parameters.BY_NAME[k].default for k in SETTINGS}
        super().__init__(name, renderer_settings(defaults), **kwargs)
        for k in SETTINGS:
            spec = parameters.BY_NAME[k]
            self.declare_parameter(k, spec.default, parameters.descriptor(spec))
        values = {k: self.get_parameter(k).value for k in SETTINGS}
        for k, v in values.items():
            reason = parameters.check(k, v)
            if reason:
                raise ValueError(f"parameter {reason}")
        spec = parameters.BY_NAME["haptic_priority"]
        self.declare_parameter(spec.name, spec.default, parameters.descriptor(spec))
        self.asked_priority = self.get_parameter(spec.name).value
        reason = parameters.check(spec.name, self.asked_priority)
        if reason:
            raise ValueError(f"parameter {reason}")
        self.configure(renderer_settings(values))
        self.models_rejected = 0
        self.model_sub = self.create_subscription(topics.LOCAL_MODEL.type, topics.LOCAL_MODEL.name, self._on_model, MODEL_QOS)
        self.fast_subscriptions.append(self.model_sub)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_model(self, msg) -> None:
        try:
            fields = adapt.local_model_from_msg(msg)
        except adapt.AdapterError as e:
            self.models_rejected += 1
            self.get_logger().warning(f"tool/local_model rejected: {e}", throttle_duration_sec=1.0)
            return
        self.set_model(fields)

    def _on_set_parameters(self, changes):
        values = {k: v for k, v in self.settings.items() if k in SETTINGS}
        for change in changes:
            if change.name not in SETTINGS:
                continue
            reason = parameters.check(change.name, change.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            values[change.name] = change.value
        self.configure({**renderer_settings(values), "bounds": self.settings.get("bounds")})
        return SetParametersResult(successful=True)


def main(args=None):
    logs.configure()
    rclpy.init(args=args)
    node = None
    try:
        node = RemoteRenderer()
        node.priority = raise_priority(node.asked_priority)
        node.get_logger().info(f"rendering {node.wrench_pub.topic_name} at {node.settings['haptic_rate_hz']:g} Hz "
                               f"from {node.model_sub.topic_name} and {node.pose_sub.topic_name}")
        node.run(lambda: True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as e:
        print(f"gfem_haptics: {e}", file=sys.stderr)
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
