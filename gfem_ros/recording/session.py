"""Sessions: what the node records, how a recording is replayed, and how a bag stands in for a device.

A session MCAP (`gfem_ros.recording`, as `ros2 bag record` writes it) holds the node's topics as
they went over the wire (inputs at arrival, outputs at publication) plus three step topics that
make a replay deterministic, because which pose a step used depends on thread timing:

    /gfem/step/tool_pose  PoseStamped     the pose step k used (scene frame), stamp = its end time
    /gfem/step/wrench     WrenchStamped   the step's contact force on the tool (world frame)
    /gfem/step/cut        PolygonStamped  a cut applied at the start of that step
    /gfem/step/cut_edges  std_msgs/String the edges that cut damaged, written right after it
                                          (JSON: {"edges": [[a, b], ...] node pairs, "t": [...]
                                          where the cut crossed each, from node a, "direction",
                                          "depth": its sweep)
    /gfem/step/command    std_msgs/String any other request applied at the start of that step
                                          (JSON: {"op": "pin", "id", "center", "radius"},
                                          {"op": "release", "id"}, {"op": "mode", "mode"},
                                          {"op": "reset"}, {"op": "dt", "dt"}, {"op":
                                          "stiffness_every", "count"}, {"op": "save", "directory",
                                          "stem"}); sessions before issue 19 wrote the first three
                                          on /gfem/step/attach, which replay still reads

With several instruments (node parameter `instruments`) the first keeps the two topics above;
every other instrument <name> has its own, and a grasper its jaw angle, written before the first
instrument's pose (which starts the step in a replay):

    /gfem/step/instrument/<name>/pose    PoseStamped    the pose step k used (not the first's)
    /gfem/step/instrument/<name>/jaw     JointState     a grasper's jaw angle that step used
    /gfem/step/instrument/<name>/wrench  WrenchStamped  its force (not the first's)

The requests of a step are written in the order the step applied them (gfem_sim.commands), and
a metadata record "gfem" holds the node's parameters at start-up (scene, resolution, rate,
solver, ...); a parameter change that affects the simulation is one of the requests above.
`replay` rebuilds that simulation, feeds it the step poses and requests in order, and compares
its wrench and surface with the recorded ones. Which edges a cut damages is a geometric decision on the
positions of that moment, which another CPU reproduces only to rounding: replay applies the
recorded edges (the recorded topology) and counts the edges a recomputation disagrees with.
"""

from __future__ import annotations

import ast
import json
import logging
import time

from geometry_msgs.msg import PolygonStamped, PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState
import numpy as np
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

from gfem_ros import parameters
from gfem_ros.recording.reader import read_messages, read_metadata, summary
from gfem_ros.recording.writer import McapRecorder, RecordingError
from gfem_ros.topics import MESH_QOS
import gfem_sim
from gfem_sim.commands import Cut, Export, Pin, Release, Reset, SetStiffnessEvery, SetTimeStep, SetToolMode
from gfem_sim.fem.fracture import CutEdges
from gfem_sim.visual import build_visual_surface
import msg_adapters as adapt

log = logging.getLogger("gfem")

STEP_POSE = "/gfem/step/tool_pose"
STEP_WRENCH = "/gfem/step/wrench"
STEP_CUT = "/gfem/step/cut"
STEP_COMMAND = "/gfem/step/command"
STEP_ATTACH = "/gfem/step/attach"  # sessions recorded before issue 19 (pin, release, mode)
STEP_CUT_EDGES = "/gfem/step/cut_edges"
STEP_INSTRUMENT = "/gfem/step/instrument/"  # + <name>/pose, <name>/jaw, <name>/wrench
METADATA = "gfem"
RUN_METADATA = "gfem_run"


def _ns(t: float) -> int:
    return int(round(t * 1e9))


class SessionRecorder:
    """The node's side: topics registered once, then raw bytes or messages written as they pass."""

    def __init__(self, path, parameters: dict, layout: str = "file", split_seconds: float = 0.0):
        self.mcap = McapRecorder(path, layout=layout, split_seconds=split_seconds)
        self.path = str(path)
        self.mcap.add_metadata(METADATA, {k: repr(v) for k, v in parameters.items()})
        self._default_qos = QoSProfile(depth=10)
        for topic, type_name in ((STEP_POSE, "geometry_msgs/msg/PoseStamped"), (STEP_WRENCH, "geometry_msgs/msg/WrenchStamped"),
                                 (STEP_CUT, "geometry_msgs/msg/PolygonStamped"), (STEP_COMMAND, "std_msgs/msg/String"),
                                 (STEP_CUT_EDGES, "std_msgs/msg/String")):
            self.mcap.add_topic(topic, type_name, self._default_qos)
        names = list(parameters.get("instruments", ["tool"]))
        for i, name in enumerate(names):
            if i:
                self.mcap.add_topic(f"{STEP_INSTRUMENT}{name}/pose", "geometry_msgs/msg/PoseStamped", self._default_qos)
                self.mcap.add_topic(f"{STEP_INSTRUMENT}{name}/wrench", "geometry_msgs/msg/WrenchStamped", self._default_qos)
            if parameters.get(f"{name}_shape") == "grasper":
                self.mcap.add_topic(f"{STEP_INSTRUMENT}{name}/jaw", "sensor_msgs/msg/JointState", self._default_qos)
        self.error = None

    def add_topic(self, topic: str, type_name: str, qos) -> None:
        self.mcap.add_topic(topic, type_name, qos)

    def write(self, topic: str, data, now_ns: int | None = None) -> None:
        """Record bytes (or a message object, serialized here) on `topic` at `now_ns` (wall clock)."""
        if self.error is not None:
            return
        if not isinstance(data, (bytes, bytearray)):
            data = serialize_message(data)

        try:
            self.mcap.write(topic, bytes(data), time.time_ns() if now_ns is None else now_ns)
        except RecordingError as e:  # e.g. disk full: stop recording, not the node
            self.error = str(e)

    def write_step(self, sim, report) -> None:
        """The step records of one `Simulation.step` (see the module docstring)."""
        stamp = report.time
        now = time.time_ns()
        for request in report.requests:  # in the order applied
            if isinstance(request, Cut):
                self.write(STEP_CUT, adapt.polygon_stamped_msg(request.polyline, stamp, "world"), now)
                self.write(STEP_CUT_EDGES, cut_edges_msg(sim.model.mesh, request), now)
            else:
                self.write(STEP_COMMAND, command_msg(request), now)
        steps = report.instruments or {}
        for i, (name, step) in enumerate(steps.items()):  # the others' inputs before the step's trigger
            if i:
                self.write(f"{STEP_INSTRUMENT}{name}/pose", adapt.pose_stamped_msg(step.position, step.orientation, stamp, "world"), now)
            if step.jaw is not None:
                self.write(f"{STEP_INSTRUMENT}{name}/jaw", adapt.jaw_state_msg(step.jaw, stamp, f"{name}_jaw"), now)
        self.write(STEP_POSE, adapt.pose_stamped_msg(report.tool_position, report.tool_orientation, stamp, "world"), now)
        force, torque = sim.local_model.force, sim.local_model.torque
        self.write(STEP_WRENCH, adapt.wrench_stamped_msg(force, torque, stamp, "world"), now)
        for i, name in enumerate(steps):
            if i:
                model = sim.local_models[name]
                self.write(f"{STEP_INSTRUMENT}{name}/wrench", adapt.wrench_stamped_msg(model.force, model.torque, stamp, "world"), now)

    @property
    def dropped(self) -> int:
        """Messages refused over the writer's queue limit."""
        return self.mcap.dropped

    @property
    def queued_bytes(self) -> int:
        return self.mcap.queued_bytes

    def close(self) -> None:
        self.mcap.close()


class RunRecorder:
    """`gfem run --record`: a headless run as a session. Log time = start time + simulation time;
    the surface every step, the first tool's pose and force (world frame) on the step topics,
    and a metadata record "gfem_run" with the run's arguments (for `replay`)."""

    def __init__(self, path, run_args: dict, scene, model):
        self.mcap = McapRecorder(path)
        self.mcap.add_metadata(RUN_METADATA, {k: repr(v) for k, v in run_args.items()})
        self.mcap.add_topic("/surface_mesh", "shape_msgs/msg/Mesh", MESH_QOS)
        for topic, type_name in (("/surface_points", "sensor_msgs/msg/PointCloud2"), (STEP_POSE, "geometry_msgs/msg/PoseStamped"),
                                 (STEP_WRENCH, "geometry_msgs/msg/WrenchStamped")):
            self.mcap.add_topic(topic, type_name, QoSProfile(depth=10))
        self.mesh = scene.mesh
        self.visual = build_visual_surface(scene.mesh)
        self._damaged = 0
        self.t0 = time.time_ns()
        self.mcap.write("/surface_mesh", adapt.mesh_cdr(self.visual.vertices(scene.mesh.vertices), self.visual.triangles), self.t0)

    def write_step(self, sim, state, control, t: float) -> None:
        now = self.t0 + _ns(t)
        damage = state.damage.numpy()
        positions = state.positions.numpy()
        if not np.all(np.abs(positions) <= np.finfo(np.float32).max):  # NaN fails too
            return  # a diverging run: its surface no longer fits the float32 messages (gfem run exits 3)
        if np.count_nonzero(damage) != self._damaged:
            self._damaged = int(np.count_nonzero(damage))
            self.visual = build_visual_surface(self.mesh, damage != 0, state.cut_parameter.numpy())
            self.mcap.write("/surface_mesh", adapt.mesh_cdr(self.visual.vertices(positions), self.visual.triangles), now)
        self.mcap.write("/surface_points", adapt.pointcloud2_cdr(self.visual.vertices(positions), t, "world"), now)
        if control.tool_count:
            tool = control.tools[0]
            force, torque, _ = sim.contact_wrench(state, control)
            self.mcap.write(STEP_POSE, _cdr(adapt.pose_stamped_msg(tool.position, tool.orientation, t, "world")), now)
            self.mcap.write(STEP_WRENCH, _cdr(adapt.wrench_stamped_msg(force[0], torque[0], t, "world")), now)

    def close(self) -> None:
        self.mcap.close()


def command_msg(command) -> String:
    """A request other than a cut (gfem_sim.commands) as a std_msgs/String holding JSON (json
    writes floats exactly)."""
    if isinstance(command, Pin):
        data = {"op": "pin", "id": command.anchor_id, "center": [float(v) for v in command.center], "radius": command.radius}
    elif isinstance(command, Release):
        data = {"op": "release", "id": command.anchor_id}
    elif isinstance(command, SetToolMode):
        data = {"op": "mode", "mode": command.mode}
    elif isinstance(command, Reset):
        data = {"op": "reset"}
    elif isinstance(command, SetTimeStep):
        data = {"op": "dt", "dt": command.dt}
    elif isinstance(command, SetStiffnessEvery):
        data = {"op": "stiffness_every", "count": command.count}
    elif isinstance(command, Export):
        data = {"op": "save", "directory": command.directory, "stem": command.stem}
    else:
        raise TypeError(f"not a recordable request: {command!r}")
    return String(data=json.dumps(data))


def _apply_command(sim, text: str, export_dir) -> bool:
    """Queue a recorded request (see `command_msg`) on `sim`; a save only with `export_dir`
    (into it). True if it was a save."""
    op = json.loads(text)
    kind = op["op"]
    if kind == "pin":
        sim.pin(op["id"], op["center"], op["radius"])
    elif kind == "release":
        sim.release(op["id"])
    elif kind == "mode":
        sim.set_tool_mode(op["mode"])
    elif kind == "reset":
        sim.request_reset()
    elif kind == "dt":
        sim.set_time_step(op["dt"])
    elif kind == "stiffness_every":
        sim.set_stiffness_every(op["count"])
    elif kind == "save":
        if export_dir is not None:
            sim.request_export(export_dir, op["stem"])
        return True
    else:
        raise ValueError(f"unknown recorded request {kind!r}")
    return False


def cut_edges_msg(mesh, cut: Cut) -> String:
    """The edges a cut damaged, and its sweep, as a std_msgs/String holding JSON: node pairs
    (readable without our edge numbering) and cut parameters (json writes floats exactly)."""
    edges = cut.edges
    return String(data=json.dumps({"edges": mesh.edges[edges.edges].tolist(), "t": [float(t) for t in edges.parameters],
                                   "direction": [float(v) for v in cut.direction], "depth": float(cut.depth)}))


def cut_sweep_from_msg(text: str) -> tuple:
    """(direction, depth) of a `cut_edges_msg` text; (None, None) in sessions that predate them."""
    data = json.loads(text)
    return data.get("direction"), data.get("depth")


def cut_edges_from_msg(mesh, text: str) -> CutEdges:
    """The `CutEdges` of a `cut_edges_msg` text, on `mesh`; ValueError if a pair is no edge of it."""
    data = json.loads(text)
    pairs = np.sort(np.asarray(data["edges"], dtype=np.int64).reshape(-1, 2), axis=1)
    n = mesh.node_count
    keys = mesh.edges[:, 0].astype(np.int64) * n + mesh.edges[:, 1]  # ascending: edges are sorted rows
    wanted = pairs[:, 0] * n + pairs[:, 1]
    ids = np.minimum(np.searchsorted(keys, wanted), keys.shape[0] - 1)
    if not np.array_equal(keys[ids], wanted):
        raise ValueError("recorded cut edges are not edges of this mesh (recorded with another scene or resolution?)")
    return CutEdges(ids, np.asarray(data["t"], dtype=np.float64))


def _cdr(msg) -> bytes:
    return serialize_message(msg)


def run_arguments(path) -> dict | None:
    """The `gfem run` arguments a headless run session was recorded with (None: a node session)."""
    run = read_metadata(path).get(RUN_METADATA)
    return None if run is None else {k: ast.literal_eval(v) for k, v in run.items()}


def session_parameters(path) -> dict:
    """The node parameters a session was recorded with."""
    raw = read_metadata(path).get(METADATA)
    if raw is None:
        raise ValueError(f"{path}: no '{METADATA}' metadata record: not a gfem session")
    return {k: ast.literal_eval(v) for k, v in raw.items()}


def replay(path, device: str = "cpu", progress: bool = True, export_dir=None) -> dict:
    """Re-run a recorded session from its step inputs and compare with what was recorded.

    Returns the max deviation of the step wrench [N] (absolute and relative to the largest
    recorded force; every instrument's), of the surface vertices [m] (every recorded `surface_points` frame, matched to
    the step that preceded it in the file) and whether each recorded topology was reproduced;
    `cuts`, how many of them were applied as recorded (`cuts_with_recorded_edges`; sessions
    recorded before cut edges were recorded have none, and their cuts are recomputed) and by how
    many edges recomputing those on the replayed state differs (`cut_edges_recomputed_differently`);
    `resets` and `saves`, the recorded requests of those kinds; `rollbacks`, the diverged steps the
    replay retook (a recorded session's rollbacks happen again, at the same steps). A save writes its files again,
    at the same step and with the same names, only into `export_dir` (None: not written).
    """
    if run_arguments(path) is not None:
        raise ValueError(f"{path}: a `gfem run` session: replay it with gfem_app.replay (it re-runs the run)")
    dev = gfem_sim.init(device)
    sim = parameters.simulation(session_parameters(path), dev)
    total = summary(path)["message_count"]
    wrench_dev, force_max, vertex_dev, frames, steps, topologies, topology_ok = 0.0, 0.0, 0.0, 0, 0, 0, True
    cuts = {"cuts": 0, "cuts_with_recorded_edges": 0, "cut_edges_recomputed_differently": 0, "resets": 0, "saves": 0}
    # The next step's requests in recorded order: [polyline, CutEdges, direction, depth] of a cut
    # (the last three None until its cut_edges record, or in old sessions), or a command's JSON.
    pending = []
    last_report = time.monotonic()
    for i, (topic, _, _, data) in enumerate(read_messages(path)):
        if topic == STEP_CUT:
            pending.append([adapt.polyline_from_msg(deserialize_message(data, PolygonStamped))[0], None, None, None])
        elif topic == STEP_CUT_EDGES and pending and isinstance(pending[-1], list):
            text = deserialize_message(data, String).data
            pending[-1][1:] = [cut_edges_from_msg(sim.model.mesh, text), *cut_sweep_from_msg(text)]
        elif topic in (STEP_COMMAND, STEP_ATTACH):
            pending.append(deserialize_message(data, String).data)
        elif topic.startswith(STEP_INSTRUMENT):
            name, kind = topic[len(STEP_INSTRUMENT):].rsplit("/", 1)
            if kind == "pose":  # latest wins, like the first's: set now, used by the next step
                position, quaternion, _, _ = adapt.pose_from_msg(deserialize_message(data, PoseStamped))
                sim.set_tool_pose(position, quaternion, name)
            elif kind == "jaw":
                sim.set_jaw(adapt.jaw_from_msg(deserialize_message(data, JointState))[0], name)
            elif kind == "wrench":
                force, _, _, _ = adapt.wrench_from_msg(deserialize_message(data, WrenchStamped))
                wrench_dev = max(wrench_dev, float(np.linalg.norm(sim.local_models[name].force - force)))
                force_max = max(force_max, float(np.linalg.norm(force)))
        elif topic == STEP_POSE:
            position, quaternion, _, _ = adapt.pose_from_msg(deserialize_message(data, PoseStamped))
            for request in pending:
                if isinstance(request, list):
                    polyline, edges, direction, depth = request
                    sim.cut(polyline, direction, depth, edges=edges)
                    cuts["cuts"] += 1
                    cuts["cuts_with_recorded_edges"] += edges is not None
                else:
                    cuts["saves"] += _apply_command(sim, request, export_dir)
                    cuts["resets"] += json.loads(request)["op"] == "reset"
            pending = []
            sim.set_tool_pose(position, quaternion)
            cuts["cut_edges_recomputed_differently"] += sim.step().cut_mismatches
            steps += 1
        elif topic == STEP_WRENCH:
            force, _, _, _ = adapt.wrench_from_msg(deserialize_message(data, WrenchStamped))
            wrench_dev = max(wrench_dev, float(np.linalg.norm(sim.local_model.force - force)))
            force_max = max(force_max, float(np.linalg.norm(force)))
        elif topic.endswith("surface_points") and steps > 0:
            recorded = adapt.pointcloud2_points(data)
            ours = sim.surface()[0].astype(np.float32).astype(np.float64)  # as published: float32
            if ours.shape == recorded.shape:
                vertex_dev = max(vertex_dev, float(np.abs(ours - recorded).max()))
                frames += 1
            else:
                topology_ok = False
        elif topic.endswith("surface_mesh") and steps > 0:
            _, F = adapt.mesh_from_cdr(data)
            topologies += 1
            topology_ok &= bool(np.array_equal(F, sim.visual.triangles))
        if progress and time.monotonic() - last_report > 2.0:
            log.info("replay: %d/%d messages, %d steps", i + 1, total, steps)
            last_report = time.monotonic()
    return {
        "session": str(path), "device": str(dev), "steps": steps, "surface_frames": frames, "topologies": topologies,
        "wrench_max_deviation_n": wrench_dev, "wrench_max_n": force_max,
        "wrench_max_relative_deviation": wrench_dev / force_max if force_max > 0 else 0.0,
        "surface_max_deviation_m": vertex_dev, "topology_reproduced": topology_ok, "rollbacks": sim.rollbacks, **cuts,
    }
