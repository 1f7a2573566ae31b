"""The haptic renderer as a ROS node of its own interpreter: device pose in, wrench out at 1 kHz.

It renders what the node's in-thread haptic loop renders (gfem_sim.haptics.rendering.HapticModel:
clamped, push-only, passive, crossed over between models, faded when stale or diverged), with
the node's pose checks (gfem_ros.input_checks.PoseGate) and the same topics and QoS, from the
latest local contact model someone feeds it (`set_model`: the node's shared memory in the child
process, the tool/local_model topic in `gfem_haptics`).

One thread does everything, so nothing here waits for a lock: `run` waits on the renderer's
subscriptions until the next tick is due and renders. It waits with one rcl wait set of its own
(`_SubscriptionWait`), not the executor: rclpy's spin_once rebuilds its wait set from every entity
of the node in Python, ~0.3 ms a call on the 2-core dev machine, a third of the tick; the
executor still runs every `SERVICE_PERIOD` for the rest (parameter services). A wrench answers each new pose as soon as it arrives (at most one
per 0.95 periods), and without new poses the tick renders at `haptic_rate_hz` from the latest
one, so the device's pose-to-wrench latency is the middleware's, not a wait for the next tick.
A render more than half a period after its tick is a deadline miss (counted; the schedule then
restarts from now, as gfem_ros.rate.FixedRate does).
"""

from __future__ import annotations

from collections import deque
from contextlib import ExitStack
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message

from gfem_ros import topics
from gfem_ros.input_checks import PoseGate, take_pose
from gfem_sim.fem.contact import quaternion_to_matrix
from gfem_sim.haptics.rendering import HapticModel, LocalContactModel
import msg_adapters as adapt

__all__ = ["SETTINGS", "HapticRenderer", "renderer_settings"]

SETTINGS = ("haptic_rate_hz", "max_force", "force_scale", "tool_frame", "pose_scale", "pose_offset", "pose_frame",
            "workspace_margin", "max_pose_jump", "max_stamp_lead", "max_stamp_age")
"""The node parameters the renderer takes (same names, meaning and defaults: gfem_ros.parameters)."""

_MIN_GAP = 0.95  # of a period: the closest two wrenches may follow each other
SERVICE_PERIOD = 0.05  # [s] between two turns of the executor (parameter services, /diagnostics)


class _SubscriptionWait:
    """Waits for messages on a few subscriptions with one rcl wait set and runs their callbacks
    (what an executor does for them, without its Python bookkeeping; rclpy 7.1's own calls)."""

    def __init__(self, context, subscriptions):
        self._context = context
        self._subs = list(subscriptions)
        with context.handle:
            self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout: float) -> None:
        with ExitStack() as stack:
            stack.enter_context(self._context.handle)
            handles = [s.handle for s in self._subs]
            for h in handles:
                stack.enter_context(h)
            ws = self._ws
            ws.clear_entities()
            for h in handles:
                ws.add_subscription(h)
            ws.wait(max(int(timeout * 1e9), 0))
            ready = ws.get_ready_entities("subscription")
            for sub, h in zip(self._subs, handles):
                if h.pointer in ready:
                    taken = h.take_message(sub.msg_type, sub.raw)
                    if taken is not None:
                        sub.callback(taken[0])


def renderer_settings(params: dict, bounds=None) -> dict:
    """The renderer's settings from node parameters (`SETTINGS`) and the scene's bounds (lo, hi)
    [m] (None: unknown yet, no workspace check)."""
    s = {k: params[k] for k in SETTINGS}
    s["haptic_priority"] = str(params.get("haptic_priority", "normal"))
    s["pose_offset"] = [float(v) for v in s["pose_offset"]]
    s["bounds"] = None if bounds is None else [[float(v) for v in b] for b in bounds]
    return s


class HapticRenderer(Node):
    """See the module docstring. `settings`: `renderer_settings(...)`; `pose_topic` and
    `wrench_topic`: the node's resolved names; `log_wrench(bytes, time_ns)`: also called with
    each published wrench's serialized bytes (the node records them), or None; `log_pose`: the
    same for each pose received, refused ones too."""

    def __init__(self, name: str, settings: dict, pose_topic: str = topics.POSE.name,
                 wrench_topic: str = topics.WRENCH.name, namespace: str | None = None, log_wrench=None,
                 log_pose=None, **kwargs):
        super().__init__(name, namespace=namespace or "", **kwargs)
        self.settings = {}
        self.gate = None
        self.haptic = None
        self._log_wrench, self._log_pose = log_wrench, log_pose
        self._pose = None  # (position, quaternion, stamp msg, arrival monotonic, sequence) in scene units
        self._pose_seq = 0
        self._answered = 0
        self._latency_ms = deque(maxlen=5000)
        self.counts = {"ticks": 0, "misses": 0, "wrenches": 0, "poses_received": 0, "poses_rejected": 0,
                       "poses_too_old": 0, "pose_resettles": 0, "resets": 0}
        self._resets = None  # the simulation's reset count of the current HapticModel
        self._model_arrival = None
        self.state = "starting"
        self.status_message = ""
        self.priority = "normal"  # what gfem_ros.realtime.raise_priority got, for /diagnostics
        self.configure(settings)
        self._new_haptic()
        self.pose_sub = self.create_subscription(PoseStamped, pose_topic, self._on_pose, topics.POSE.qos)
        self.fast_subscriptions = [self.pose_sub]  # waited on by the loop itself (see the module docstring)
        self.wrench_pub = self.create_publisher(WrenchStamped, wrench_topic, topics.WRENCH.qos)
        self.diag_pub = self.create_publisher(topics.DIAGNOSTICS.type, topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.qos)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    # -- inputs ----------------------------------------------------------------------------------
    def configure(self, settings: dict) -> None:
        """New settings (a parameter changed): the pose checks keep their stream state."""
        s = dict(settings)
        bounds = s.get("bounds") or [[-np.inf] * 3, [np.inf] * 3]
        gate = PoseGate(s["pose_frame"], bounds, s["workspace_margin"], s["max_pose_jump"], s["max_stamp_lead"],
                        max_age=s["max_stamp_age"])
        self.gate = gate if self.gate is None else gate.carry_over(self.gate)
        self.settings = s
        self.period = 1.0 / float(s["haptic_rate_hz"])
        if self.haptic is not None:
            self.haptic.max_force = float(s["max_force"])

    def _new_haptic(self) -> None:
        self.haptic = HapticModel(max_force=self.settings["max_force"])
        self._fresh = True  # the first model ramps in from zero (a restarted renderer must not jump)

    def _on_pose(self, msg: PoseStamped) -> None:
        arrival = time.monotonic()
        if self._log_pose is not None:
            self._log_pose(serialize_message(msg), time.time_ns())  # as received, bad ones included
        s = self.settings
        taken = take_pose(self.gate, msg, s["pose_scale"], s["pose_offset"], 1e-9 * self.get_clock().now().nanoseconds,
                          self.counts, s.get("instrument", "tool"), self.get_logger())
        if taken is None:  # the one pose gate of this instrument
            return
        position, quaternion = taken
        self._pose_seq += 1
        self._pose = (position, quaternion, msg.header.stamp, arrival, self._pose_seq)
        self.on_pose(position, quaternion, msg.header.stamp, self._pose_seq)

    def on_pose(self, position, quaternion, stamp, count: int) -> None:
        """Hook: an accepted pose (scene frame; `stamp` the message's builtin Time); the child
        hands it to the simulation here."""

    def set_model(self, fields: dict) -> None:
        """A new local contact model (`msg_adapters.local_model_from_vector` fields). One taken
        after a reset of the simulation restarts the rendering (as the node's reset does)."""
        if self._resets is not None and fields["resets"] != self._resets:
            self._new_haptic()
            self._latency_ms.clear()
            self.counts["resets"] += 1
        self._resets = fields["resets"]
        if fields["bounds"] is not None and not self.settings.get("bounds") and np.all(np.isfinite(fields["bounds"])):
            self.configure({**self.settings, "bounds": [list(map(float, b)) for b in fields["bounds"]]})
        model = LocalContactModel(fields["position"], fields["force"], fields["torque"], fields["stiffness"],
                                  fields["torque_stiffness"], fields["time"])
        if self._fresh and fields["valid"]:
            # Ramp in over the fade time: a zero model just before this one, crossed over from.
            zero = np.zeros((3, 3))
            self.haptic.update(LocalContactModel(model.position, np.zeros(3), np.zeros(3), zero, zero,
                                                 model.time - self.haptic.fade_time))
            self._fresh = False
        if not fields["valid"]:  # a diverged step: never rendered, the force fades out instead
            model.force = np.full(3, np.nan)
        self.haptic.update(model)
        self._model_arrival = time.monotonic()

    def fade_out(self, why: str, state: str = "parent_lost") -> None:
        """The simulation is gone (or the node stops this renderer): fade the force to zero from
        what the hand feels now; `state` says which ("parent_lost" or "stopped")."""
        self.haptic.update(LocalContactModel(np.zeros(3), np.full(3, np.nan), np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))))
        self.state, self.status_message = state, why

    # -- the loop --------------------------------------------------------------------------------
    def run(self, keep_going, poll=None, status_every: float = 0.01) -> None:
        """Render until `keep_going()` is false (or the context shuts down); `poll()` is called
        before every render (the child reads its shared memory there); `self.write_status()`
        (a hook, by default nothing) every `status_every` [s], /diagnostics every second."""
        self.state = "running" if self.state == "starting" else self.state
        waiter = _SubscriptionWait(self.context, self.fast_subscriptions)
        last = time.monotonic()
        deadline = last + self.period
        next_status = next_diag = next_service = last
        while keep_going() and self.context.ok():
            now = time.monotonic()
            if now >= next_service:
                self.executor_.spin_once(timeout_sec=0.0)
                next_service = now + SERVICE_PERIOD
                now = time.monotonic()
            pose = self._pose
            new_pose = pose is not None and pose[4] != self._answered
            due = now >= deadline or (new_pose and now - last >= _MIN_GAP * self.period)
            if not due:
                wait = deadline - now
                if new_pose:  # too soon after the last wrench: answer at the gap's end
                    wait = min(wait, last + _MIN_GAP * self.period - now)
                waiter.wait(wait)
                continue
            if now - deadline > 0.5 * self.period:
                self.counts["misses"] += 1
            if poll is not None:
                poll()
            self._render(now, now - last)
            last = now
            deadline = now + self.period
            self.counts["ticks"] += 1
            if now >= next_status:
                self.write_status()
                next_status = now + status_every
            if now >= next_diag:
                self.publish_diagnostics()
                next_diag = now + 1.0

    def _render(self, now: float, elapsed: float) -> None:
        pose = self._pose
        if pose is None:
            # Nothing to answer yet: a wrench stamped with this clock would be followed by ones
            # stamped with the device's, and the stamps would jump (back, if it lags).
            return
        position, quaternion, stamp, arrival, seq = pose
        dt = min(max(elapsed, 0.1 * self.period), 5.0 * self.period)
        force, torque = self.haptic.force(position, dt=dt)
        R = quaternion_to_matrix(quaternion)
        scale = self.settings["force_scale"]
        self.last_wrench = (scale * (R.T @ force), scale * (R.T @ torque), stamp)
        msg = adapt.wrench_stamped_msg(self.last_wrench[0], self.last_wrench[1], stamp, self.settings["tool_frame"])
        if self._log_wrench is not None:
            data = serialize_message(msg)
            self._log_wrench(data, time.time_ns())
            self.wrench_pub.publish(data)
        else:
            self.wrench_pub.publish(msg)
        self.counts["wrenches"] += 1
        if seq != self._answered:
            self._answered = seq
            self._latency_ms.append(1e3 * (time.monotonic() - arrival))

    # -- what it reports -------------------------------------------------------------------------
    def write_status(self) -> None:
        """Hook: the child writes `status()` to shared memory here."""

    def status(self) -> dict:
        latency = np.array(self._latency_ms) if self._latency_ms else np.full(1, np.nan)
        force, torque, stamp = getattr(self, "last_wrench", (np.zeros(3), np.zeros(3), None))
        age = time.monotonic() - self._model_arrival if self._model_arrival is not None else -1.0
        d = {"pid": os.getpid(), "heartbeat": time.monotonic(), **self.counts,
             "latency_ms_median": float(np.median(latency)), "latency_ms_p99": float(np.percentile(latency, 99)),
             "dissipated_j": self.haptic.dissipated, "state": self.state, "model_age_s": age,
             "stamp_sec": stamp.sec if stamp is not None else 0, "stamp_nanosec": stamp.nanosec if stamp is not None else 0}
        d.update({f"force_{a}": float(v) for a, v in zip("xyz", force)})
        d.update({f"torque_{a}": float(v) for a, v in zip("xyz", torque)})
        return d

    def publish_diagnostics(self) -> None:
        d = self.status()
        status = DiagnosticStatus(name="gfem: haptic renderer", hardware_id=f"pid {d['pid']}")
        age = d["model_age_s"]
        if self.state == "parent_lost":
            status.level, status.message = DiagnosticStatus.ERROR, f"{self.status_message}: the force faded to zero"
        elif self.state == "stopped":
            status.level, status.message = DiagnosticStatus.OK, f"{self.status_message}: the force faded to zero"
        elif age < 0.0:
            status.level, status.message = DiagnosticStatus.WARN, "no local contact model yet: rendering no force"
        elif age > self.haptic.stale_time:
            status.level, status.message = DiagnosticStatus.WARN, (
                f"no new local contact model for {age:.1f} s (simulation stalled?): the force faded to zero")
        else:
            status.level, status.message = DiagnosticStatus.OK, "rendering"
        d["priority"] = self.priority
        status.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in d.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self):
        self.executor_.shutdown(timeout_sec=1.0)
        return super().destroy_node()
