"""One instrument's side of gfem_node: its pose and jaw in, its wrench out, its haptic loop.

Each instrument `<name>` of the node's `instruments` parameter has (relative names, remappable):

    sub <name>/measured_cp      PoseStamped (best effort, depth 1): the latest pose wins
    sub <name>/jaw/measured_js  sensor_msgs/JointState, graspers only: position[0] is the jaw
                                angle [rad] (CRTK's jaw), 0 closed .. <name>_max_jaw_angle
    pub <name>/contact_wrench   WrenchStamped in <name>_frame, from its own renderer
    pub <name>/local_model      Float64MultiArray (msg_adapters.local_model): each step's model

Poses pass the instrument's pose gate (each device has its own history); a refused pose or jaw
angle is dropped, counted and logged. The renderer (`haptic_renderer`) renders the force at the
instrument's latest pose from its own local contact model, stamped with that pose's stamp:
  process  a child process of its own (gfem_ros.haptics, the default). It alone reads the 1 kHz
           pose stream and its gate is the instrument's: the node's executor takes no pose.
           Each step takes the child's latest accepted pose from shared memory (and puts it on
           /tf); the child's counts become the node's, and while the node records, the child
           logs every pose it received for the session.
  thread   a thread of the node; the node subscribes to the pose and gates it
  remote   none (gfem_haptics beside the device renders <name>/local_model); the node
           subscribes to the pose and gates it
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import threading
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
from sensor_msgs.msg import JointState

from gfem_ros.haptics.process import HapticProcess, model_vector
from gfem_ros.haptics.renderer import renderer_settings
from gfem_ros.input_checks import POSE_COUNTS, take_pose
from gfem_ros.rate import FixedRate
from gfem_ros.topics import JAW_QOS, LOCAL_MODEL, POSE_QOS, WRENCH_DEPTH
from gfem_sim.errors import GfemError
from gfem_sim.fem.contact import quaternion_to_matrix
from gfem_sim.haptics.rendering import HapticModel
import msg_adapters as adapt

__all__ = ["InstrumentIO"]

@dataclass(eq=False)  # hashed by identity: the recorder maps endpoints to its channels
class Topic:
    """A topic the node records but does not subscribe to (the renderer process reads it)."""
    topic_name: str
    msg_type: type
    qos_profile: object


class InstrumentIO:
    """The topics, pose gate and haptic loop of one instrument of `node` (a GfemNode)."""

    def __init__(self, node, name: str):
        self.node, self.name = node, name
        self.instrument = node.sim.instrument(name)
        self.haptic = HapticModel(max_force=node.params["max_force"])
        self.haptic_lock = threading.Lock()
        self.pose_lock = threading.Lock()
        self.pose = None  # the latest accepted: (position, quaternion, stamp msg, arrival monotonic, sequence), scene units
        self._seq = 0
        self.gate = node.make_pose_gate()
        self.rate = FixedRate(node.params["haptic_rate_hz"])
        if node.params["haptic_renderer"] == "process":  # the child takes the pose stream (see the module)
            self.pose_sub = Topic(node.resolve_topic_name(f"{name}/measured_cp"), PoseStamped, POSE_QOS)
        else:
            self.pose_sub = node.create_subscription(PoseStamped, f"{name}/measured_cp", self._on_pose, POSE_QOS)
        self.jaw_sub = None
        if self.instrument.grasper:
            self.jaw_sub = node.create_subscription(JointState, f"{name}/jaw/measured_js", self._on_jaw, JAW_QOS)
        self.wrench_pub = node.create_publisher(WrenchStamped, f"{name}/contact_wrench", WRENCH_DEPTH)
        self.model_pub = node.create_publisher(LOCAL_MODEL.type, f"{name}/local_model", LOCAL_MODEL.qos)
        self.process = None  # its HapticProcess (haptic_renderer: process), made by make_renderer
        self._renderer_pose_count = 0
        self._counted = dict.fromkeys(POSE_COUNTS, 0)  # the renderer's pose counts added to node.stats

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
        p = node.params
        taken = take_pose(self.gate, msg, p["pose_scale"], p["pose_offset"], 1e-9 * node.get_clock().now().nanoseconds,
                          node.stats, self.name, node.get_logger())
        if taken is None:
            return
        position, quaternion = taken
        node.sim.set_tool_pose(position, quaternion, self.name)  # normalises the quaternion (the one place that does)
        node.record_frame(self.frame, position, quaternion, msg.header.stamp)
        with self.pose_lock:
            self._seq += 1
            self.pose = (position, quaternion, msg.header.stamp, arrival, self._seq)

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

    # -- the renderer process -------------------------------------------------------------------
    def make_renderer(self) -> None:
        """Its renderer process, where `haptic_renderer` is process (started by start_renderer)."""
        node = self.node
        if node.params["haptic_renderer"] != "process":
            return
        recording = node.recorder is not None
        record = (lambda data, ns: node.record(self.wrench_pub, data)) if recording else None
        record_pose = (lambda data, ns: node.record(self.pose_sub, data)) if recording else None
        # The default instrument's renderer node is <node>_haptics, as with one tool.
        name = f"{node.get_name()}_haptics" if self.name == "tool" else f"{node.get_name()}_{self.name}_haptics"
        self.process = HapticProcess(name, node.get_namespace(), self.pose_sub.topic_name, self.wrench_pub.topic_name,
                                     self._settings(), lambda msg: node.publish(self.wrench_pub, msg), node.get_logger(), record,
                                     record_pose, self._take_counts)

    def _settings(self) -> dict:
        return {**renderer_settings(self.node.params, self.node.bounds), "tool_frame": self.frame, "instrument": self.name}

    def _take_counts(self, counts: dict) -> None:
        """The renderer's pose counts (totals over its restarts) into the node's (watcher thread)."""
        for k in POSE_COUNTS:
            self.node.stats[k] += counts[k] - self._counted[k]
            self._counted[k] = counts[k]

    def start_renderer(self) -> None:
        if self.process is not None:
            self.process.start()

    def stop_renderer(self) -> None:
        if self.process is not None:
            self.process.stop()

    def configure_renderer(self) -> None:
        """A node parameter changed: the renderer process takes the new settings."""
        if self.process is not None and self.process.channel is not None:
            self.process.configure(self._settings())

    def haptic_counts(self) -> tuple[int, int]:
        """(ticks, deadline misses) of its haptic loop so far, wherever it runs."""
        if self.process is not None:
            c = self.process.counts()
            return c["ticks"], c["misses"]
        return self.rate.ticks, self.rate.misses

    # -- simulation thread -----------------------------------------------------------------------
    def take_renderer_pose(self) -> None:
        """The step's pose: the latest the renderer process accepted (a new one is also put on
        /tf, at the step rate)."""
        if self.process is None:
            return
        latest = self.process.latest_pose()
        if latest is not None and latest[2] != self._renderer_pose_count:
            position, quaternion, count, (sec, nanosec) = latest
            self._renderer_pose_count = count
            stamp = Time(sec=sec, nanosec=nanosec)
            self.node.sim.set_tool_pose(position, quaternion, self.name)
            self.node.record_frame(self.frame, position, quaternion, stamp)
            with self.pose_lock:
                self.pose = (position, quaternion, stamp, None, count)  # no arrival time: the child measures latency

    def hand_over(self, model, valid: bool) -> None:
        """A step's local contact model to the renderer (a diverged step's, `valid` False, is
        never rendered: the force fades out instead) and on <name>/local_model."""
        node = self.node
        vector = model_vector(model, valid, node.stats["resets"], 1e-9 * node.get_clock().now().nanoseconds, node.bounds)
        if self.process is not None:
            self.process.write_model(vector)
        elif node.params["haptic_renderer"] == "thread":
            self.update(model if valid else replace(model, force=np.full(3, np.nan)))
        self.model_pub.publish(adapt.local_model_msg(vector))

    def update(self, model) -> None:
        """A new local contact model for the haptic thread."""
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
