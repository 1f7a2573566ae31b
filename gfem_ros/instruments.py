"""One instrument's side of gfem_node: its pose and jaw in, its wrench out, its haptic loop.

Each instrument `<name>` of the node's `instruments` parameter has (relative names, remappable):

    sub <name>/measured_cp      PoseStamped (best effort, depth 1): the latest pose wins
    sub <name>/jaw/measured_js  sensor_msgs/JointState, graspers only: position[0] is the jaw
                                angle [rad] (CRTK's jaw), 0 closed .. <name>_max_jaw_angle
    pub <name>/contact_wrench   WrenchStamped in <name>_frame, from its own haptic thread

Poses pass the node's pose gate (one per instrument: each device has its own history); a
refused pose or jaw angle is dropped, counted and logged. The haptic loop renders the force at
the instrument's latest pose from its own local contact model, stamped with that pose's stamp.
"""

from __future__ import annotations

import threading
import time

from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
from sensor_msgs.msg import JointState

from gfem_ros.rate import FixedRate
from gfem_ros.topics import JAW_QOS, POSE_QOS, WRENCH_DEPTH
from gfem_sim.errors import GfemError
from gfem_sim.fem.contact import quaternion_to_matrix
from gfem_sim.haptics.rendering import HapticModel
import msg_adapters as adapt

__all__ = ["InstrumentIO"]


class InstrumentIO:
    """The topics, pose gate and haptic loop of one instrument of `node` (a GfemNode)."""

    def __init__(self, node, name: str):
        self.node, self.name = node, name
        self.instrument = node.sim.instrument(name)
        self.haptic = HapticModel(max_force=node.params["max_force"])
        self.haptic_lock = threading.Lock()
        self.pose_lock = threading.Lock()
        self.pose = None  # (position, quaternion, stamp msg, arrival monotonic, sequence) in scene units
        self._seq = 0
        self.gate = node.make_pose_gate()
        self.rate = FixedRate(node.params["haptic_rate_hz"])
        self.pose_sub = node.create_subscription(PoseStamped, f"{name}/measured_cp", self._on_pose, POSE_QOS)
        self.jaw_sub = None
        if self.instrument.grasper:
            self.jaw_sub = node.create_subscription(JointState, f"{name}/jaw/measured_js", self._on_jaw, JAW_QOS)
        self.wrench_pub = node.create_publisher(WrenchStamped, f"{name}/contact_wrench", WRENCH_DEPTH)

    @property
    def endpoints(self) -> list:
        """Its subscriptions and publisher (what a session records)."""
        return [e for e in (self.pose_sub, self.jaw_sub, self.wrench_pub) if e is not None]

    @property
    def frame(self) -> str:
        return self.node.params[f"{self.name}_frame"]

    # -- inputs (executor thread) ----------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        node = self.node
        arrival = time.monotonic()
        node.record(self.pose_sub, msg)  # as received, bad ones included
        position, quaternion, stamp, frame = adapt.pose_from_msg(msg)
        position = node.params["pose_scale"] * position + np.asarray(node.params["pose_offset"], float)
        settled = self.gate.resettled
        ok, reason = self.gate.check(position, quaternion, stamp, frame, 1e-9 * node.get_clock().now().nanoseconds)
        if not ok:
            if self.gate.refused == "too_old":
                node.stats["poses_too_old"] += 1
            node.reject("poses_rejected", f"{self.name} pose rejected: {reason}")
            return
        if self.gate.resettled != settled:
            node.stats["pose_resettles"] += 1
            node.get_logger().warning(f"{self.name}: the device stayed {self.gate.settle} poses away from the last accepted pose: "
                                      "taken as a real move (re-homed device?)", throttle_duration_sec=1.0)
        node.sim.set_tool_pose(position, quaternion, self.name)  # normalises the quaternion (the one place that does)
        node.record_frame(self.frame, position, quaternion, msg.header.stamp)
        with self.pose_lock:
            self._seq += 1
            self.pose = (position, quaternion, msg.header.stamp, arrival, self._seq)
        node.stats["poses_received"] += 1

    def _on_jaw(self, msg: JointState) -> None:
        node = self.node
        node.record(self.jaw_sub, msg)
        try:
            angle, _ = adapt.jaw_from_msg(msg)
            node.sim.set_jaw(angle, self.name)
        except (GfemError, adapt.AdapterError) as e:
            node.reject("jaws_rejected", f"{self.name} jaw rejected: {e}")
            return
        node.stats["jaws_received"] += 1

    # -- simulation thread -----------------------------------------------------------------------
    def update(self, model) -> None:
        """A new local contact model for the haptic loop."""
        with self.haptic_lock:
            self.haptic.update(model)

    def restart(self) -> None:
        """After a reset: a fresh haptic model (no stored energy, no last force)."""
        with self.haptic_lock:
            self.haptic = HapticModel(max_force=self.node.params["max_force"])

    def set_max_force(self, value: float) -> None:
        with self.haptic_lock:
            self.haptic.max_force = float(value)

    # -- haptic thread ---------------------------------------------------------------------------
    def render(self, stop: threading.Event, on_latency) -> None:
        """The haptic loop, until `stop`: the wrench at the latest pose, at the haptic rate."""
        node = self.node
        answered = 0
        while self.rate.wait(stop):
            with self.pose_lock:
                pose = self.pose
            if pose is None:
                # Nothing to answer yet: a wrench stamped with the node's clock would be followed by
                # ones stamped with the device's, and the stamps would jump (back, if it lags).
                continue
            position, quaternion, stamp, arrival, seq = pose
            with self.haptic_lock:
                force, torque = self.haptic.force(position, dt=self.rate.period)
            R = quaternion_to_matrix(quaternion)
            scale = node.params["force_scale"]
            msg = adapt.wrench_stamped_msg(scale * (R.T @ force), scale * (R.T @ torque), stamp, self.frame)
            node.publish(self.wrench_pub, msg)
            node.stats["wrenches_published"] += 1
            if seq != answered:
                answered = seq
                on_latency(1e3 * (time.monotonic() - arrival))
