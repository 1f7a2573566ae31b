"""gfem_node: a teleop tool's pose and cut lines in; contact wrench, deforming surface and the
tool's frame (/tf, where tf2_msgs is built: tools/build_tf2_msgs.py) out.

A thin node: parameters, topics, threads. The physics is `gfem_sim.simulation.Simulation`.

    gfem_node --ros-args --params-file config/gfem.yaml -p device:=cuda
    ros2 run gfem gfem_node                       (after a colcon build)

Sculpting and surgery tools: `anchor` (visualization_msgs/Marker, a SPHERE: ADD pins the nodes
inside it, ADD again with the same id and size moves them along, DELETE / DELETEALL releases),
the `tool_mode` parameter (brush: the tool grabs and drags the surface it touches) and the
`~/save` service (std_srvs/Trigger: the tet mesh and the watertight surface into `export_dir`).

Instruments (`instruments` parameter, default one, `tool`): each has its own pose, jaw and wrench
topics and haptic loop (gfem_ros/instruments.py); all their wrenches come from one step.

Threads, data flowing one way through locks:
  * ROS I/O: a SingleThreadedExecutor (subscriptions, the reset and save services, parameter
    changes, /diagnostics). The latest pose wins: it overwrites the previous one, nothing queues.
  * simulation: steps at `rate_hz` against the monotonic clock, then hands the new local contact
    model to the haptic loop and publishes the surface (mesh on topology change, points at
    `mesh_publish_hz`, marker at `marker_hz`).
  * haptic, one per instrument: at `haptic_rate_hz` renders the force at the instrument's latest
    pose from its local contact model (gfem_sim.haptics: clamped, passive) and publishes it in its
    frame, stamped with the stamp of the pose it answers, so any subscriber can read the
    pose-to-wrench latency.
    With `haptic_renderer: process` (the default) each instrument's loop is not a thread but a
    child process with its own interpreter and ROS context, fed through shared memory
    (gfem_ros.haptics); with `remote` no renderer runs here. Each step's model is also published
    on <name>/local_model.
Deadline misses of both loops are counted and reported on /diagnostics, never hidden.
"""

from __future__ import annotations

from collections import deque
import json
import logging
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PolygonStamped
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from gfem_ros import parameters, topics
from gfem_ros.input_checks import check_cut_line, PoseGate
from gfem_ros.instruments import InstrumentIO
from gfem_ros.rate import FixedRate
from gfem_ros.recording.session import SessionRecorder
from gfem_ros.recording.writer import RecordingError
import gfem_sim
from gfem_sim import logs
from gfem_sim.errors import GfemError
from gfem_sim.kernels import prepare_kernels
import msg_adapters as adapt



class GfemNode(Node):
    def __init__(self, name: str = "gfem", **kwargs):
        super().__init__(name, **kwargs)
        for spec in parameters.SPECS:
            self.declare_parameter(spec.name, spec.default, parameters.descriptor(spec))
        p = {spec.name: self.get_parameter(spec.name).value for spec in parameters.SPECS}
        reason = parameters.check("instruments", p["instruments"])
        if reason:
            raise GfemError(f"parameter {reason}")
        self._specs = {spec.name: spec for spec in parameters.SPECS}
        for instrument in p["instruments"]:  # the default instrument's are in SPECS already
            for spec in parameters.instrument_specs(instrument):
                if spec.name not in self._specs:
                    self.declare_parameter(spec.name, spec.default, parameters.descriptor(spec))
                    self._specs[spec.name] = spec
                    p[spec.name] = self.get_parameter(spec.name).value
        for name_, value in p.items():
            reason = parameters.check(name_, value, self._specs[name_])
            if reason:
                raise GfemError(f"parameter {reason}")
        self.params = p
        self.add_on_set_parameters_callback(self._on_set_parameters)

        device = gfem_sim.init(p["device"])
        self.sim = parameters.simulation(p, device)
        scene = self.sim.scene
        prepare_kernels(device)
        self.bounds = self.sim.scene.mesh.bounds
        self._record_failed = False
        self._record_error = ""
        # Reset and save requests go into the simulation's queue (so a session records them as
        # step events); the service waits on these, which the simulation thread serves in order.
        self._resets = deque()  # threading.Event per queued reset
        self._saves = deque()  # (threading.Event, result dict) per queued export
        self._stop = threading.Event()
        self._threads = []
        self.stats = {
            "poses_received": 0, "poses_rejected": 0, "cuts_received": 0, "cuts_rejected": 0, "cut_edges": 0,
            "wrenches_published": 0, "meshes_published": 0, "points_published": 0, "markers_published": 0,
            "non_finite_steps": 0, "resets": 0, "rollbacks": 0, "unrecovered_steps": 0, "cuts_missed": 0,
            "pose_resettles": 0, "poses_too_old": 0, "anchors_received": 0, "anchors_rejected": 0, "saves": 0,
            "jaws_received": 0, "jaws_rejected": 0,
        }
        self._step_ms = deque(maxlen=1000)
        self._local_ms = deque(maxlen=1000)
        self._latency_ms = deque(maxlen=5000)
        self._last_report = None
        self._sim_rate = FixedRate(p["rate_hz"], catch_up=p["catch_up_steps"])
        # Where the counters of this run start (the first step, then each reset): (monotonic time,
        # sim deadline misses, haptic ticks, haptic deadline misses) then. None before the first step.
        self._epoch = None

        sub = lambda t, callback: self.create_subscription(t.type, t.name, callback, t.qos)  # noqa: E731
        pub = lambda t: self.create_publisher(t.type, t.name, t.qos)  # noqa: E731
        self.instruments = [InstrumentIO(self, name) for name in self.sim.instruments]
        self.cut_sub = sub(topics.CUT_LINE, self._on_cut_line)
        self.anchor_sub = sub(topics.ANCHOR, self._on_anchor)
        self.mesh_pub = pub(topics.SURFACE_MESH)
        self.points_pub = pub(topics.SURFACE_POINTS)
        self.marker_pub = pub(topics.SURFACE_MARKER)
        self.diag_pub = pub(topics.DIAGNOSTICS)
        self.tf_pub = self._tf_publisher()
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/save", self._on_save)
        self.sim.set_tool_mode(p["tool_mode"])
        self.recorder = None
        if p["record"]:
            self._start_recording(p["record"], p["record_layout"], p["record_split_s"])
        for i in self.instruments:  # after the recorder: a renderer process records what it publishes
            i.make_renderer()
        self.create_timer(1.0, self._publish_diagnostics)
        m = self.sim.model
        self.get_logger().info(
            f"scene {scene.name}: {m.tet_count} tets, {m.node_count} nodes on {device}; "
            f"{p['rate_hz']:g} Hz simulation (dt {self.sim.dt:g} s), {p['haptic_rate_hz']:g} Hz wrench; "
            f"instruments {', '.join(f'{i.name} ({i.instrument.shape})' for i in self.instruments)}"
        )

    def _tf_publisher(self):
        """The /tf publisher (tf2_ros's dynamic broadcaster QoS), or None where tf2_msgs is not
        built or does not load: then /tf is recorded only, and this says so once."""
        TFMessage = topics.tf_message_class()
        reason = "tf2_msgs is not installed"
        if TFMessage is not None:
            try:
                return self.create_publisher(TFMessage, topics.TF, topics.TF_QOS)
            except Exception as e:  # a broken build: UnsupportedTypeSupport, a missing library
                reason = f"tf2_msgs does not load ({e})"
        self.get_logger().warning(f"{reason}: {topics.TF} is recorded but not broadcast "
                                  "(tools/build_tf2_msgs.py builds it; make venv runs it)")
        return None

    # The first instrument's side, under the names the one-tool node had (tests, tools read them).
    pose_sub = property(lambda self: self.instruments[0].pose_sub)
    wrench_pub = property(lambda self: self.instruments[0].wrench_pub)
    haptic = property(lambda self: self.instruments[0].haptic)
    gate = property(lambda self: self.instruments[0].gate)
    _pose = property(lambda self: self.instruments[0].pose)
    _haptic_rate = property(lambda self: self.instruments[0].rate)
    haptic_process = property(lambda self: self.instruments[0].process)

    def _haptic_counts(self) -> tuple[int, int]:
        """(ticks, deadline misses) of the first instrument's haptic loop so far, wherever it runs."""
        return self.instruments[0].haptic_counts()

    def get_logger(self):
        """The node's rcl logger, or once the context is shut down (SIGINT) the Python "gfem"
        logger: rcl's would print "Failed to publish log message to rosout" instead of the line."""
        return super().get_logger() if self.context.ok() else _AFTER_SHUTDOWN

    # -- recording -------------------------------------------------------------------------------
    def _start_recording(self, path: str, layout: str, split_s: float) -> None:
        if split_s > 0 and layout != "rosbag2":
            raise GfemError(f"parameter record_split_s is {split_s:g}: splitting needs record_layout:=rosbag2 (a bag folder of pieces)")
        try:
            self.recorder = SessionRecorder(path, self.params, layout, split_s)
        except FileExistsError:
            raise GfemError(f"parameter record: {path!r} exists; gfem_node does not overwrite recordings") from None
        except (RecordingError, OSError) as e:  # e.g. the disk is already full: simulate anyway
            self._record_failed = True
            self._record_error = str(e)
            self.get_logger().error(f"recording not started: {e} (the simulation goes on)")
            return
        self._recorded = {}
        endpoints = [e for i in self.instruments for e in i.endpoints]
        for endpoint in (*endpoints, self.cut_sub, self.anchor_sub, self.mesh_pub, self.points_pub, self.diag_pub):
            topic = endpoint.topic_name  # resolved, as ros2 bag records it
            self.recorder.add_topic(topic, _type_name(endpoint.msg_type), endpoint.qos_profile)
            self._recorded[endpoint] = topic
        self.recorder.add_topic(topics.TF, topics.TF_TYPE, topics.TF_QOS)
        self.get_logger().info(f"recording the session to {path}")

    def _record(self, endpoint, data) -> None:
        topic = self._recorded.get(endpoint) if self.recorder is not None else None
        if topic is not None:  # the marker is for RViz only: not recorded
            self.recorder.write(topic, data)
            if self.recorder.error and not self._record_failed:
                self._record_failed = True
                self.get_logger().error(f"recording stopped: {self.recorder.error} (the simulation goes on)")

    def _publish(self, publisher, data) -> None:
        publisher.publish(data)
        self._record(publisher, data)

    record, publish = _record, _publish  # for the instruments (gfem_ros/instruments.py)

    def record_frame(self, frame: str, position, quaternion, stamp) -> None:
        """An accepted pose as the world -> `frame` transform on /tf (see topics.TF): broadcast
        where tf2_msgs is built, and recorded."""
        if self.tf_pub is not None or self.recorder is not None:
            stamp = stamp if (stamp.sec or stamp.nanosec) else self._stamp()
            tf = adapt.tf_message_cdr([(self.params["world_frame"], frame, position, quaternion / np.linalg.norm(quaternion))], stamp)
            if self.tf_pub is not None:
                self.tf_pub.publish(tf)  # the very bytes the session records
            if self.recorder is not None:
                self.recorder.write(topics.TF, tf)

    # -- life cycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the simulation and haptic threads (the executor is the caller's)."""
        self._publish_mesh()
        loops = [(self._simulation_loop, "gfem-simulation")]
        if self.params["haptic_renderer"] == "thread":
            loops += [(lambda i=i: self._until_shutdown(lambda: i.render(self._stop, self._latency_ms.append)), f"gfem-haptic-{i.name}")
                      for i in self.instruments]
        for i in self.instruments:  # a renderer process each (haptic_renderer: process), waited for until it renders
            i.start_renderer()
        for target, name in loops:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=10.0)
        self._threads = []
        for i in self.instruments:
            i.stop_renderer()  # the force fades out; the last wrenches are recorded

    def destroy_node(self):
        self.stop()
        if self.recorder is not None:
            self.recorder.close()  # summary and footer: the file is complete
            self.get_logger().info(f"session recorded to {self.recorder.path}")
            self.recorder = None
        return super().destroy_node()

    # -- inputs (executor thread) ----------------------------------------------------------------
    def _on_cut_line(self, msg: PolygonStamped) -> None:
        self._record(self.cut_sub, msg)
        polyline, frame = adapt.polyline_from_msg(msg)
        reason = check_cut_line(polyline, frame, self.params["world_frame"], self.bounds, self.params["cut_depth"])
        if reason:
            self._reject("cuts_rejected", f"cut_line rejected: {reason}")
            return
        try:
            self.sim.cut(polyline, self.params["cut_direction"], self.params["cut_depth"])
        except GfemError as e:
            self._reject("cuts_rejected", f"cut_line rejected: {e}")
            return
        self.stats["cuts_received"] += 1

    def _on_anchor(self, msg: Marker) -> None:
        self._record(self.anchor_sub, msg)
        try:
            if msg.action == Marker.DELETEALL:
                self.sim.release()
            elif msg.action == Marker.DELETE:
                self.sim.release(msg.id)
            elif msg.action == Marker.ADD:
                if msg.type != Marker.SPHERE:
                    raise GfemError(f"type {msg.type}: an anchor is a SPHERE marker (type {Marker.SPHERE})")
                frame = msg.header.frame_id
                if frame and frame != self.params["world_frame"]:
                    raise GfemError(f"frame {frame!r}: anchors are given in {self.params['world_frame']!r}")
                c = msg.pose.position  # the scene's frame, like cut lines (pose_scale is the device's)
                self.sim.pin(msg.id, np.array([c.x, c.y, c.z]), 0.5 * msg.scale.x)  # a sphere marker's scale is its diameter
            else:
                raise GfemError(f"action {msg.action}: allowed ADD (pin or move), DELETE, DELETEALL")
        except GfemError as e:
            self._reject("anchors_rejected", f"anchor rejected: {e}")
            return
        self.stats["anchors_received"] += 1

    def _on_save(self, request, response):
        done, result = threading.Event(), {}
        self._saves.append((done, result))  # before the request: the step that serves it finds it
        stem = time.strftime(f"{self.sim.scene.name}-%Y%m%d-%H%M%S") + f"-{self.sim.steps:06d}"
        self.sim.request_export(self.params["export_dir"], stem)
        if not self._wait_for_simulation(done):
            response.success, response.message = False, "save timed out (simulation thread busy or stopping)"
        elif "error" in result:
            response.success, response.message = False, result["error"]
        else:
            response.success, response.message = True, json.dumps(result)
        return response

    def _reject(self, counter: str, message: str) -> None:
        self.stats[counter] += 1
        # One log line per second at most (a glitching device can send a thousand a second);
        # the counters on /diagnostics count every one.
        self.get_logger().warning(message, throttle_duration_sec=1.0)

    reject = _reject

    def _on_reset(self, request, response):
        done = threading.Event()
        self._resets.append(done)  # before the request: the step that serves it finds it
        self.sim.request_reset()
        response.success = self._wait_for_simulation(done)
        response.message = "reset to the rest state" if response.success else "reset timed out (simulation thread busy or stopping)"
        return response

    def _wait_for_simulation(self, done: threading.Event, timeout: float = 30.0) -> bool:
        """Wait (in the executor thread) for the simulation thread to serve a request, but not
        past a shutdown: a SIGINT must not wait out the timeout inside a service callback."""
        deadline = time.monotonic() + timeout
        while not done.wait(timeout=0.1):
            if self._stop.is_set() or not self.context.ok() or time.monotonic() > deadline:
                return False
        return True

    def make_pose_gate(self) -> PoseGate:
        p = self.params
        return PoseGate(p["pose_frame"], self.bounds, p["workspace_margin"], p["max_pose_jump"], p["max_stamp_lead"],
                        max_age=p["max_stamp_age"])

    _pose_gate = make_pose_gate

    def _on_set_parameters(self, changes):
        for change in changes:
            reason = parameters.check(change.name, change.value, self._specs.get(change.name))
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        for change in changes:
            self.params[change.name] = change.value
            if change.name == "rate_hz":
                self._sim_rate.set_rate(change.value)
                self.sim.set_time_step(1.0 / change.value)  # at the next step: a recorded request
            elif change.name == "stiffness_every":
                self.sim.set_stiffness_every(change.value)
            elif change.name == "haptic_rate_hz":
                for i in self.instruments:
                    i.rate.set_rate(change.value)
            elif change.name == "tool_mode":
                self.sim.set_tool_mode(change.value)
            elif change.name == "max_force":
                for i in self.instruments:
                    i.set_max_force(change.value)
            elif change.name in ("pose_frame", "workspace_margin", "max_pose_jump", "max_stamp_lead", "max_stamp_age"):
                for i in self.instruments:
                    i.gate = self._pose_gate().carry_over(i.gate)
        for i in self.instruments:
            i.configure_renderer()
        return SetParametersResult(successful=True)

    # -- simulation thread -----------------------------------------------------------------------
    def _simulation_loop(self) -> None:
        self._until_shutdown(self._simulate)

    def _until_shutdown(self, loop) -> None:
        # On SIGINT/SIGTERM rclpy shuts the context down before destroy_node stops this thread:
        # a publish may then fail, which ends the loop quietly instead of with a traceback.
        try:
            loop()
        except Exception:
            if self._stop.is_set() or not self.context.ok():
                return
            raise

    def _simulate(self) -> None:
        next_points = next_marker = time.monotonic()
        while self._sim_rate.wait(self._stop):
            epoch = (time.monotonic(), self._sim_rate.misses, *self._haptic_counts())
            self._epoch = self._epoch or epoch
            for i in self.instruments:
                i.take_renderer_pose()
            report = self.sim.step()
            if report.reset:
                self._restart(epoch)
            for i in self.instruments:  # never render a diverged step: the force fades out instead
                i.hand_over(self.sim.local_models[i.name], not report.rolled_back)
            if report.rolled_back:
                self.stats["rollbacks"] += 1
                self.stats["unrecovered_steps"] += int(not report.recovered)
                self.get_logger().warning(
                    "a step diverged: rolled back and retaken with the safer solver" if report.recovered else
                    "a step diverged twice: the body is held at its last good state", throttle_duration_sec=1.0)
            for event in report.anchor_events or ():
                if "not pinned" in event:
                    self.stats["anchors_rejected"] += 1
                    self.get_logger().warning(event, throttle_duration_sec=1.0)
                else:
                    self.get_logger().info(event)
            if report.cuts and report.cut_edges == 0:
                self.stats["cuts_missed"] += len(report.cuts)
                self.get_logger().warning("a cut line crossed no edge of the body", throttle_duration_sec=1.0)
            for result in report.exports:
                self._saved(result)
            if self.recorder is not None:
                self.recorder.write_step(self.sim, report)  # before this step's surface frames
            self._step_ms.append(report.step_ms)
            self._local_ms.append(report.local_model_ms)
            self._last_report = report
            self.stats["cut_edges"] += report.cut_edges
            self.stats["non_finite_steps"] += int(not report.finite)
            if report.topology_changed:
                self._publish_mesh()
            now = time.monotonic()
            points_hz, marker_hz = self.params["mesh_publish_hz"], self.params["marker_hz"]
            if points_hz > 0 and now >= next_points:
                vertices, _ = self.sim.surface()
                self._publish(self.points_pub, adapt.pointcloud2_cdr(vertices, self._stamp(), self.params["world_frame"]))
                self.stats["points_published"] += 1
                next_points = max(next_points + 1.0 / points_hz, now)
            if marker_hz > 0 and now >= next_marker:
                vertices, triangles = self.sim.surface()
                self._publish(self.marker_pub, adapt.marker_cdr(vertices, triangles, stamp=self._stamp(), frame_id=self.params["world_frame"], ns="gfem"))
                self.stats["markers_published"] += 1
                next_marker = max(next_marker + 1.0 / marker_hz, now)

    def _restart(self, epoch) -> None:
        """After a step that began with a reset: the run's counters restart with the simulated
        time (steps, deadline misses, haptic ticks and rate, step times, divergences), so every
        ratio on /diagnostics compares numbers of the same run. Input and output message counts
        stay totals since start-up."""
        self._epoch = epoch
        self._sim_rate.restart(epoch[0])  # the new run's simulated time starts with this step: no old lateness to make up
        for window in (self._step_ms, self._local_ms, self._latency_ms):
            window.clear()
        for key in ("rollbacks", "unrecovered_steps", "non_finite_steps", "cut_edges", "cuts_missed"):
            self.stats[key] = 0
        for i in self.instruments:
            i.restart()
        self.stats["resets"] += 1
        if self._resets:
            self._resets.popleft().set()

    def _saved(self, result: dict) -> None:
        """A step wrote an export (or failed to): tell the waiting save service."""
        if "error" in result:  # a full disk or a bad folder: said so, the simulation goes on
            self.get_logger().error(result["error"])
        else:
            self.stats["saves"] += 1
            self.get_logger().info(f"saved {result['tet_mesh']} and {result['surface']}")
        if self._saves:
            done, waiting = self._saves.popleft()
            waiting.update(result)
            done.set()

    def _publish_mesh(self) -> None:
        vertices, triangles = self.sim.surface()
        self._publish(self.mesh_pub, adapt.mesh_cdr(vertices, triangles))
        self.stats["meshes_published"] += 1

    # -- diagnostics (executor thread) -----------------------------------------------------------
    def _stamp(self):
        return self.get_clock().now().to_msg()

    def diagnostics(self) -> dict:
        """The numbers /diagnostics reports, as a dict (also used by the demo's summary)."""
        started, sim_misses, haptic_ticks, haptic_misses = self._epoch or (time.monotonic(), 0, 0, 0)
        elapsed = time.monotonic() - started
        ticks_now, misses_now = self._haptic_counts()
        renderers = [i.process.counts() for i in self.instruments if i.process is not None]
        haptic_ticks = ticks_now - haptic_ticks if self._epoch else 0
        step_ms = np.array(self._step_ms) if self._step_ms else np.zeros(1)
        latency = np.array(self._latency_ms) if self._latency_ms else np.full(1, np.nan)
        renderer = renderers[0] if renderers else None  # the first instrument's (the keys of the one-tool node)
        report = self._last_report
        sim = self.sim
        d = {
            "steps": sim.steps,
            "sim_time_s": sim.time,
            "real_time_factor": sim.time / elapsed if elapsed > 0 else 0.0,
            "step_ms_median": float(np.median(step_ms)),
            "step_ms_p99": float(np.percentile(step_ms, 99)),
            "local_model_ms_median": float(np.median(self._local_ms)) if self._local_ms else 0.0,
            "deadline_misses": self._sim_rate.misses - sim_misses,
            "haptic_ticks": haptic_ticks,
            "haptic_deadline_misses": misses_now - haptic_misses if self._epoch else 0,
            "haptic_rate_hz": haptic_ticks / elapsed if elapsed > 0 else 0.0,
            "pose_to_wrench_ms_median": renderer["latency_ms_median"] if renderer else float(np.median(latency)),
            "pose_to_wrench_ms_p99": renderer["latency_ms_p99"] if renderer else float(np.percentile(latency, 99)),
            # |b - A dv| / |b| of the last Newton iteration's linear solve: one multigrid cycle
            # leaves a large fraction of a small b (the first iteration did most of the work).
            "linear_residual": report.residual if report else 0.0,
            "damaged_edges": report.damaged_edges if report else 0,
            "topology_version": sim.topology_version,
            "haptic_energy_dissipated_j": renderer["dissipated_j"] if renderer else self.haptic.dissipated,
            "haptic_renderer": self.params["haptic_renderer"],
            "tool_mode": sim.tool_mode,
            "anchors": len(sim.attachments.anchors),
            "grabbed_nodes": 0 if sim.attachments.grab is None else int(sim.attachments.grab.nodes.size),
        }
        if sim.model.plasticity is not None:
            d["plastic_strain_max"] = float(sim.state.plastic_strain().max())
        d.update(self.stats)
        if renderer:
            d["wrenches_published"] = sum(r["wrenches"] for r in renderers)  # by the children (the node's fades: not counted)
            d["haptic_process_restarts"] = sum(i.process.restarts for i in self.instruments)
            d["haptic_priority"] = renderer["priority"]
        if self.params["record"]:
            d["recording"] = self.params["record"]
            d["recording_error"] = (self.recorder.error if self.recorder is not None else None) or self._record_error
            if self.recorder is not None:
                d["recording_dropped"] = self.recorder.dropped  # over the writer's queue limit
                d["recording_queued_bytes"] = self.recorder.queued_bytes
        return d

    def _publish_diagnostics(self) -> None:
        d = self.diagnostics()
        status = DiagnosticStatus(name="gfem: simulation", hardware_id=str(self.sim.model.device))
        if d["non_finite_steps"] or d["unrecovered_steps"]:
            status.level, status.message = DiagnosticStatus.ERROR, "diverged steps (haptic output faded; see rollbacks)"
        elif d.get("recording_error"):
            status.level, status.message = DiagnosticStatus.WARN, f"recording stopped: {d['recording_error']}"
        elif d["rollbacks"]:
            status.level, status.message = DiagnosticStatus.WARN, "steps rolled back and retaken with the safer solver"
        elif d["step_ms_median"] > 1e3 / self.params["rate_hz"]:
            status.level, status.message = DiagnosticStatus.WARN, "steps slower than rate_hz: running slower than real time"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        status.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in d.items()]
        msg = DiagnosticArray(status=[status])
        msg.status += [i.process.diagnostic_status() for i in self.instruments if i.process is not None]
        msg.header.stamp = self._stamp()
        self._publish(self.diag_pub, msg)


class _PythonLogger:
    """The calls the node makes on an rcl logger, sent to the Python "gfem" logger."""

    def __init__(self, name: str):
        self._log = logging.getLogger(name)

    def debug(self, message, **_):
        self._log.debug(message)

    def info(self, message, **_):
        self._log.info(message)

    def warning(self, message, **_):
        self._log.warning(message)

    warn = warning

    def error(self, message, **_):
        self._log.error(message)

    fatal = error


_AFTER_SHUTDOWN = _PythonLogger("gfem")


def _type_name(msg_type) -> str:
    """"geometry_msgs/msg/PoseStamped" of a message class."""
    module = msg_type.__module__.split(".")[0]
    return f"{module}/msg/{msg_type.__name__}"


def prefer_short_gil_slices() -> None:
    """The haptic thread must run every millisecond while the simulation thread is busy in
    Python (kernel launches); CPython hands the GIL over only every 5 ms by default."""
    sys.setswitchinterval(2e-4)


def usage() -> str:
    """`gfem_node --help`: how to start it, and every parameter with its default."""
    lines = ["usage: gfem_node [--help] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] [-r FROM:=TO ...]]", "",
             "The gfem simulation as a ROS 2 node (README: ROS 2 node). Parameters (default):"]
    for spec in parameters.SPECS:
        lines.append(f"  {spec.name} ({spec.default!r}{', read-only' if spec.read_only else ''}): {spec.description}")
    lines.append("Every other instrument <name> in `instruments` has tool_frame .. tool_max_jaw_angle above as "
                 "<name>_frame .. <name>_max_jaw_angle (same defaults; <name>_frame defaults to <name>).")
    return "\n".join(lines)


def main(args=None):
    argv = sys.argv[1:] if args is None else list(args)
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv  # what rclpy does not take
    if "-h" in own or "--help" in own:
        print(usage())
        return
    logs.configure()
    prefer_short_gil_slices()
    rclpy.init(args=args)
    node = None
    try:
        node = GfemNode()
        node.start()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except GfemError as e:
        logging.getLogger("gfem").error("gfem_node: %s", e)
        raise SystemExit(2)
    except Exception:
        if rclpy.ok():
            raise
        # a signal landed inside an rclpy call while the context shut down: a normal stop
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
