"""gfem_teleop: a scripted haptic device. Publishes a device-like PoseStamped stream at 1 kHz.

    gfem_teleop --ros-args -p motion:=palpate -p depth:=0.003

The motions (gfem_sim/motions.py) are written relative to a contact point on the tissue surface
(default: the middle of the `block` scene's top face) for a sphere of `tool_radius`:

  hold     hover 5 mm above the surface
  palpate  press `depth` in and out, once per `period` (raised cosine: smooth, no velocity jumps)
  press    press `depth` in over half a period and hold the tool there (held-pose force jitter)
  drag     press `depth` in over half a period, then slide +-`amplitude` along x
  cut      slide along x across the surface and, half way, publish the traced line on `cut_line`
  tear     press 2 * `depth` in and pull sideways fast (4 * amplitude / period): a shear that tears
           a fracturing scene
  two_arm  two instruments, named by `arms` (default grasper, blade): the first, a grasper
           pointing down, closes its jaws on the surface and retracts the fold (pose and
           `<arm>/jaw/measured_js`); the second, a blade, cuts beside it and then publishes the
           traced line on `cut_line` (gfem_sim/motions.py: two_arm). For a node started with
           instruments:=[grasper, blade], grasper_shape:=grasper, blade_shape:=blade.

It starts once `min_subscribers` subscribers take the pose (default 1: the node's renderer
process, or the node itself with another renderer), at `priority` (normal, nice, fifo:
gfem_ros.realtime); `summary:=true` prints what it got as JSON, `trace:=FILE` writes every
wrench (arrival, age, pose stamp, force).
"""

from __future__ import annotations

import json
import threading
import time

from geometry_msgs.msg import PolygonStamped, PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from gfem_sim.motions import cut_polyline, MOTIONS, position, two_arm, two_arm_cut_polyline, TWO_ARM_MOTIONS
from gfem_ros.rate import FixedRate
from gfem_ros.realtime import raise_priority
import msg_adapters as adapt

class TeleopNode(Node):
    def __init__(self, name: str = "gfem_teleop", **kwargs):
        super().__init__(name, **kwargs)
        defaults = {"motion": "palpate", "rate_hz": 1000.0, "contact": [0.0, 0.0, 0.0], "tool_radius": 0.005,
                    "depth": 0.003, "amplitude": 0.02, "period": 2.0, "duration": 0.0, "frame_id": "world",
                    "reliable": False, "summary": False, "arms": ["grasper", "blade"], "jaw_length": 0.02,
                    "trace": "", "priority": "normal", "min_subscribers": 1}
        for k, v in defaults.items():
            self.declare_parameter(k, v)
        self.p = {k: self.get_parameter(k).value for k in defaults}
        if self.p["motion"] not in MOTIONS + TWO_ARM_MOTIONS:
            raise ValueError(f"parameter motion is {self.p['motion']!r}; allowed: {', '.join(MOTIONS + TWO_ARM_MOTIONS)}")
        self.two_arm = self.p["motion"] in TWO_ARM_MOTIONS
        arms = list(self.p["arms"]) if self.two_arm else ["tool"]
        if self.two_arm and (len(arms) != 2 or len(set(arms)) != 2):
            raise ValueError(f"parameter arms is {arms}; two_arm needs two different instrument names (grasper, blade)")
        self.arms = arms
        reliability = ReliabilityPolicy.RELIABLE if self.p["reliable"] else ReliabilityPolicy.BEST_EFFORT
        qos = QoSProfile(depth=1, reliability=reliability, history=HistoryPolicy.KEEP_LAST)
        self.pose_pubs = {arm: self.create_publisher(PoseStamped, f"{arm}/measured_cp", qos) for arm in arms}
        self.pose_pub = self.pose_pubs[arms[0]]
        self.jaw_pub = self.create_publisher(JointState, f"{arms[0]}/jaw/measured_js", qos) if self.two_arm else None
        self.cut_pub = self.create_publisher(PolygonStamped, "cut_line", 10)
        # Like a device driver it also takes the force commands back, and measures what it gets.
        for arm in arms:
            self.create_subscription(WrenchStamped, f"{arm}/contact_wrench", self._on_wrench, 10)
        self.wrench_arrivals = []
        self.wrench_ages_ms = []
        self.wrench_stamps = []  # [s] of the poses they answer
        self.wrench_forces = []
        self.t0 = None  # [s] the motion's start (device clock)
        self.max_force = 0.0
        self.published = 0
        self.cut_sent = False
        self.priority = "normal"  # what main's raise_priority got
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="gfem-teleop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        force, _, stamp, _ = adapt.wrench_from_msg(msg)
        self.wrench_arrivals.append(time.monotonic())
        # The node stamps each wrench with the stamp of the pose it answers: its age is the
        # pose-to-wrench latency as the device sees it (same clock on one machine).
        self.wrench_ages_ms.append(1e3 * (1e-9 * self.get_clock().now().nanoseconds - stamp))
        self.max_force = max(self.max_force, float(np.linalg.norm(force)))
        self.wrench_stamps.append(stamp)
        self.wrench_forces.append(force.tolist())

    def summary(self) -> dict:
        """What the device side saw: poses sent, wrench rate and latency, largest force."""
        arrivals = np.array(self.wrench_arrivals)
        ages = np.array(self.wrench_ages_ms[len(self.wrench_ages_ms) // 10:])  # past discovery
        span = arrivals[-1] - arrivals[0] if arrivals.size > 1 else 0.0
        return {
            "motion": self.p["motion"],
            "poses_published": self.published,
            "wrenches_received": int(arrivals.size),
            "wrench_rate_hz": float((arrivals.size - 1) / span) if span > 0 else 0.0,
            "pose_to_wrench_ms_median": float(np.median(ages)) if ages.size else None,
            "pose_to_wrench_ms_p99": float(np.percentile(ages, 99)) if ages.size else None,
            "pose_to_wrench_ms_max": float(ages.max()) if ages.size else None,
            "non_finite_wrenches": int(np.sum(~np.isfinite(np.array(self.wrench_forces, float).reshape(-1, 3)).any(axis=1))),
            "max_force_n": self.max_force,
            "cut_sent": self.cut_sent,
            "priority": self.priority,
        }

    def _loop(self) -> None:
        p = self.p
        # A scripted motion starts once someone listens (discovery takes up to a few seconds), so
        # the simulation sees all of it; a real device would just stream.
        waited = time.monotonic()
        # min_subscribers: e.g. 2 where something beside the node's renderer takes the pose too.
        cuts = self.two_arm or p["motion"] == "cut"  # and the cut line's reader, whose first line must not be lost
        while ((not all(pub.get_subscription_count() >= p["min_subscribers"] for pub in self.pose_pubs.values())
                or (cuts and not self.cut_pub.get_subscription_count())) and time.monotonic() - waited < 10.0):
            if self._stop.wait(0.01):
                return
        rate = FixedRate(p["rate_hz"])
        t0 = self.get_clock().now().nanoseconds
        self.t0 = 1e-9 * t0
        args = dict(contact=p["contact"], tool_radius=p["tool_radius"], depth=p["depth"], amplitude=p["amplitude"], period=p["period"])
        q = np.array([0.0, 0.0, 0.0, 1.0])
        while rate.wait(self._stop):
            now = self.get_clock().now()
            t = 1e-9 * (now.nanoseconds - t0)
            if p["duration"] > 0 and t > p["duration"]:
                self._send_cut(min(t, p["duration"]), now)  # a late last tick must not skip a due cut
                break
            if self.two_arm:
                self._two_arm(t, now)
            else:
                self.pose_pub.publish(adapt.pose_stamped_msg(position(p["motion"], t, **args), q, now.to_msg(), p["frame_id"]))
                self.published += 1
            self._send_cut(t, now)
        self.done.set()

    def _send_cut(self, t: float, now) -> None:
        """The motion's cut line, once it is due (cut: half a period; two_arm: two periods, when
        the blade has gone along the line); other motions send none."""
        p = self.p
        due = 2.0 * p["period"] if self.two_arm else 0.5 * p["period"] if p["motion"] == "cut" else None
        if self.cut_sent or due is None or t < due:
            return
        line = (two_arm_cut_polyline(p["contact"], p["amplitude"]) if self.two_arm
                else cut_polyline(t, p["contact"], p["amplitude"], p["period"]))
        self.cut_pub.publish(adapt.polygon_stamped_msg(line, now.to_msg(), p["frame_id"]))
        self.cut_sent = True

    def _two_arm(self, t: float, now) -> None:
        p = self.p
        arms = two_arm(t, contact=p["contact"], jaw_length=p["jaw_length"], depth=p["depth"], amplitude=p["amplitude"],
                       period=p["period"])
        grasper, blade = self.arms
        position_, orientation, jaw = arms["grasper"]
        stamp = now.to_msg()
        self.pose_pubs[grasper].publish(adapt.pose_stamped_msg(position_, orientation, stamp, p["frame_id"]))
        self.jaw_pub.publish(adapt.jaw_state_msg(jaw, stamp, f"{grasper}_jaw"))
        self.pose_pubs[blade].publish(adapt.pose_stamped_msg(*arms["blade"], stamp, p["frame_id"]))
        self.published += 1


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = TeleopNode()
        # A device driver's loop may run at real-time priority: priority:=fifo (or nice) here.
        node.priority = raise_priority(node.p["priority"])
        node.start()
        executor = SingleThreadedExecutor()  # one for the run: rclpy.spin_once would add and remove the node each call
        executor.add_node(node)
        while rclpy.ok() and not node.done.is_set():
            executor.spin_once(timeout_sec=0.1)  # wrenches, parameter services
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop()
            if node.p["summary"]:
                print(json.dumps(node.summary()), flush=True)
            if node.p["trace"]:  # every wrench: arrival [s, monotonic], age [ms], pose stamp [s], force [N]
                with open(node.p["trace"], "w") as fh:
                    json.dump({"t0": node.t0, "arrival": node.wrench_arrivals, "age_ms": node.wrench_ages_ms,
                               "stamp": node.wrench_stamps, "force": node.wrench_forces}, fh)
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
