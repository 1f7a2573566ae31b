"""A recorded session in Rerun: the deforming surface, the tool and its wrench, the diagnostics.

    gfem view SESSION.mcap [--save out.rrd]         -> to_rerun(path, rrd_path=..., spawn=...)
    rerun SESSION.mcap                              (with `rerun-importer-gfem` on PATH)

Rerun 0.41 opens an .mcap by itself and draws PoseStamped and PointCloud2, but not shape_msgs/Mesh
or WrenchStamped; this module logs what a session means, on the timeline "ros_time" (the log time):
  world/surface        Mesh3D: topology from `surface_mesh`, vertices from each `surface_points`
                       frame (same vertex order), so cuts and deformation both show
  world/<name>         Transform3D of each instrument's `<name>/measured_cp` (default instrument:
                       `tool`), about one per mesh frame (the 1 kHz stream is subsampled), with a
                       small sphere at its origin (`world/<name>/tip`)
  world/<name>/jaws    a grasper's two jaws (LineStrips3D, instrument frame) at the angle of its
                       `<name>/jaw/measured_js`
  world/<name>/wrench  Arrows3D of the force on the instrument (its frame), one per mesh frame too
  plots/wrench/*       Scalars |F|, fx, fy, fz (N) of `tool`'s wrench: every sample, sent as columns;
                       another instrument's under plots/<name>/wrench/*
  diagnostics/<status>/<key>   Scalars of every numeric KeyValue on `/diagnostics`
The recorded pose is the device's, before the node's `pose_scale` / `pose_offset`: they are read
from the session's "gfem" metadata record (the node's parameters), so the tool sits where the
simulation put it.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import logging
import math
import os
import sys
import time

import numpy as np
from rclpy.serialization import deserialize_message
import rerun as rr
import yaml

from gfem_ros.recording.reader import read_messages, read_metadata, summary
import msg_adapters as adapt

_log = logging.getLogger("gfem")

__all__ = ["TIMELINE", "rerun_loader_main", "to_rerun"]

TIMELINE = "ros_time"
APPLICATION_ID = "gfem"
_ROLES = {  # (type, last topic name components) -> what it is
    ("shape_msgs/msg/Mesh", "surface_mesh"): "mesh",
    ("sensor_msgs/msg/PointCloud2", "surface_points"): "points",
    ("diagnostic_msgs/msg/DiagnosticArray", "diagnostics"): "diagnostics",
}
_INSTRUMENT_ROLES = {  # (type, topic suffix) -> what it is, for the topics of each instrument <name>/...
    ("geometry_msgs/msg/PoseStamped", "/measured_cp"): "pose",
    ("geometry_msgs/msg/WrenchStamped", "/contact_wrench"): "wrench",
    ("sensor_msgs/msg/JointState", "/jaw/measured_js"): "jaw",
}
_FALLBACK_FRAME_NS = 33_333_333  # subsampling period when the session has no surface frames
_SCALAR_BLOCK = 100_000  # wrench samples per send_columns call
MCAP_MAGIC = b"\x89MCAP0\r\n"
SESSION_METADATA = "gfem"  # the node's parameters (gfem_ros.recording.session.METADATA)


def _role(topic: str, type_name: str) -> str | None:
    """What a topic is: "mesh", "points", "diagnostics", or "pose", "wrench", "jaw" of an
    instrument (see `_instrument`)."""
    for (role_type, suffix), role in _ROLES.items():
        if type_name == role_type and (topic == "/" + suffix or topic.endswith("/" + suffix)):
            return role
    for (role_type, suffix), role in _INSTRUMENT_ROLES.items():
        if type_name == role_type and topic.endswith(suffix) and not topic.startswith("/gfem/step/") \
                and topic[: -len(suffix)].rsplit("/", 1)[-1]:
            return role
    return None


def _instrument(topic: str) -> str:
    """The instrument a pose, wrench or jaw topic belongs to: the name before its suffix."""
    for (_, suffix) in _INSTRUMENT_ROLES:
        if topic.endswith(suffix):
            return topic[: -len(suffix)].rsplit("/", 1)[-1]
    raise ValueError(f"{topic}: not an instrument topic")


def _message_class(type_name: str):
    # What rosidl_runtime_py.utilities.get_message does (that package is not among the wheels).
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _deserialize(data: bytes, type_name: str):
    return deserialize_message(data, _message_class(type_name))


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, so Rerun shades the surface."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    corners = F.reshape(-1)
    # bincount, not np.add.at: the same scatter-add, several times faster
    out = np.stack([np.bincount(corners, np.repeat(n[:, c], 3), minlength=len(V)) for c in range(3)], axis=1)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


class _Progress:
    """Prints "messages done / total" on stderr every `every` seconds; silent when off."""

    def __init__(self, total: int, on: bool, every: float = 2.0):
        self.total, self.on, self.every = total, on, every
        self.next = time.monotonic() + every

    def tick(self, done: int) -> None:
        if self.on and time.monotonic() >= self.next:
            self.next += self.every
            pct = 100.0 * done / self.total if self.total else 100.0
            _log.info(f"view: {done}/{self.total} messages ({pct:.0f} %)")


class _Logger:
    """Turns session messages into Rerun entities on one RecordingStream."""

    def __init__(self, rec: rr.RecordingStream, prefix: str, frame_ns: int, force_scale: float,
                 pose_scale: float, pose_offset, tool_radius: float, instruments: dict | None = None):
        self.rec, self.frame_ns, self.force_scale = rec, frame_ns, force_scale
        self.pose_scale, self.pose_offset = float(pose_scale), np.asarray(pose_offset, float).reshape(3)
        self.tool_radius = tool_radius
        self.instruments = instruments or {}  # name -> {"radius", "jaw_length"} from the session's parameters
        self.path = (lambda e: f"{prefix.strip('/')}/{e}") if prefix.strip("/") else (lambda e: e)
        self.faces = None
        self.vertex_count = 0
        self.skipped_frames = 0  # points frames with no topology yet, or another vertex count
        self.last_pose_ns, self.last_wrench_ns, self.last_jaw_ns = {}, {}, {}
        self.wrench_t, self.wrench_f = {}, {}
        # Only "ros_time": Rerun's own "log_time" would stamp everything with the conversion's clock.
        rec.set_log_time_enabled(False)
        rec.log(self.path("world"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # ROS: z up

    def _at(self, t_ns: int) -> None:
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))

    def _due(self, last: int | None, t_ns: int) -> bool:
        return last is None or t_ns - last >= self.frame_ns

    def mesh(self, t_ns: int, data: bytes) -> None:
        V, F = adapt.mesh_from_cdr(data)
        self.faces, self.vertex_count = F, len(V)
        self._at(t_ns)
        self.rec.log(self.path("world/surface"), rr.Mesh3D.from_fields(
            vertex_positions=V, triangle_indices=F, vertex_normals=_vertex_normals(V, F)))

    def points(self, t_ns: int, data: bytes) -> None:
        P = adapt.pointcloud2_points(data)
        if self.faces is None or len(P) != self.vertex_count:
            self.skipped_frames += 1
            return
        self._at(t_ns)
        # Only the vertices change per frame; Rerun keeps the latest triangle_indices.
        self.rec.log(self.path("world/surface"), rr.Mesh3D.from_fields(
            vertex_positions=P, vertex_normals=_vertex_normals(P, self.faces)))

    def pose(self, t_ns: int, data: bytes, name: str = "tool") -> None:
        if not self._due(self.last_pose_ns.get(name), t_ns):
            return  # decoded only when drawn: a session has ~1000 poses a second
        position, quaternion, _, _ = adapt.pose_from_msg(_deserialize(data, "geometry_msgs/msg/PoseStamped"))
        norm = np.linalg.norm(quaternion)
        q = quaternion / norm if norm > 0 else np.array([0.0, 0.0, 0.0, 1.0])
        if name not in self.last_pose_ns:  # the instrument's sphere, in its own frame: logged once
            radius = self.instruments.get(name, {}).get("radius", self.tool_radius)
            self.rec.log(self.path(f"world/{name}/tip"), rr.Points3D([[0.0, 0.0, 0.0]], radii=[radius]), static=True)
        self.last_pose_ns[name] = t_ns
        self._at(t_ns)
        self.rec.log(self.path(f"world/{name}"), rr.Transform3D(
            translation=self.pose_scale * position + self.pose_offset, quaternion=rr.Quaternion(xyzw=q)))

    def jaw(self, t_ns: int, data: bytes, name: str) -> None:
        if not self._due(self.last_jaw_ns.get(name), t_ns):
            return
        try:
            angle, _ = adapt.jaw_from_msg(_deserialize(data, "sensor_msgs/msg/JointState"))
        except adapt.AdapterError:
            return  # a refused jaw message (the node counted it): nothing to draw
        self.last_jaw_ns[name] = t_ns
        spec = self.instruments.get(name, {})
        length = spec.get("jaw_length", 0.02)
        tips = [length * np.array([np.cos(0.5 * angle), 0.0, s * np.sin(0.5 * angle)]) for s in (1.0, -1.0)]
        self._at(t_ns)
        # The jaws in the instrument frame (gfem_sim.instruments): from the hinge at its origin.
        self.rec.log(self.path(f"world/{name}/jaws"), rr.LineStrips3D(
            [[[0.0, 0.0, 0.0], tip] for tip in tips], radii=[spec.get("radius", self.tool_radius)], colors=[[160, 160, 170]]))

    def wrench(self, t_ns: int, data: bytes, name: str = "tool") -> None:
        force, _, _, _ = adapt.wrench_from_msg(_deserialize(data, "geometry_msgs/msg/WrenchStamped"))
        self.wrench_t.setdefault(name, []).append(t_ns)
        self.wrench_f.setdefault(name, []).append(force)
        if len(self.wrench_t[name]) >= _SCALAR_BLOCK:
            self.send_wrench_scalars(name)
        if self._due(self.last_wrench_ns.get(name), t_ns):
            self.last_wrench_ns[name] = t_ns
            self._at(t_ns)
            # The wrench is in the instrument's frame: a child of world/<name>, drawn from its origin.
            self.rec.log(self.path(f"world/{name}/wrench"), rr.Arrows3D(
                origins=[[0.0, 0.0, 0.0]], vectors=[force * self.force_scale], colors=[[255, 80, 40]]))

    def send_wrench_scalars(self, only: str | None = None) -> None:
        for name in [only] if only is not None else list(self.wrench_t):
            if not self.wrench_t.get(name):
                continue
            times = rr.TimeColumn(TIMELINE, timestamp=np.asarray(self.wrench_t[name], dtype="int64").astype("datetime64[ns]"))
            F = np.asarray(self.wrench_f[name], dtype=np.float64)
            base = "plots/wrench" if name == "tool" else f"plots/{name}/wrench"
            for key, values in (("force_norm", np.linalg.norm(F, axis=1)), ("fx", F[:, 0]), ("fy", F[:, 1]), ("fz", F[:, 2])):
                self.rec.send_columns(self.path(f"{base}/{key}"), indexes=[times], columns=rr.Scalars.columns(scalars=values))
            self.wrench_t[name], self.wrench_f[name] = [], []

    def diagnostics(self, t_ns: int, data: bytes) -> None:
        msg = _deserialize(data, "diagnostic_msgs/msg/DiagnosticArray")
        self._at(t_ns)
        for status in msg.status:
            base = f"diagnostics/{rr.escape_entity_path_part(status.name or 'status')}"
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else status.level  # a ROS byte
            self.rec.log(self.path(f"{base}/level"), rr.Scalars(float(level)))
            for kv in status.values:
                try:
                    value = float(kv.value)
                except ValueError:
                    continue  # text values (frame ids, device names) are not plotted
                if math.isfinite(value):
                    self.rec.log(self.path(f"{base}/{rr.escape_entity_path_part(kv.key)}"), rr.Scalars(value))


def to_rerun(
    mcap_path,
    rrd_path=None,
    spawn: bool = False,
    progress: bool = True,
    *,
    recording: rr.RecordingStream | None = None,
    entity_prefix: str = "",
    force_scale: float = 0.01,
    pose_scale: float | None = None,
    pose_offset=None,
    tool_radius: float = 0.003,
) -> rr.RecordingStream:
    """Log a session (an .mcap, a rosbag2 folder, or a recording cut short) to Rerun.

    Writes `rrd_path` and/or spawns a viewer; with neither, Rerun keeps the data buffered in the
    returned stream until it gets a sink (e.g. `rec.spawn()` or `rec.notebook_show()`). Passing
    `recording` logs into that stream instead (the importer: stdout). `force_scale` [m/N] sizes the
    force arrow; `pose_scale`, `pose_offset` [m] map device poses into the scene as the node did
    (default: the node parameters stored in the session, else 1 and 0).
    """
    info = summary(mcap_path)
    recorded = _node_parameters(mcap_path)
    pose_scale = float(recorded.get("pose_scale", 1.0)) if pose_scale is None else pose_scale
    pose_offset = recorded.get("pose_offset", (0.0, 0.0, 0.0)) if pose_offset is None else pose_offset
    roles = {t: _role(t, v["type"]) for t, v in info["topics"].items()}
    wanted = [t for t, r in roles.items() if r is not None]
    total = sum(info["topics"][t]["count"] for t in wanted)
    frames = sum(info["topics"][t]["count"] for t, r in roles.items() if r == "points")
    span = (info["end_ns"] - info["start_ns"]) if info["start_ns"] is not None else 0
    # ~one pose and one arrow per surface frame: the mean frame period, a little less so none is skipped
    frame_ns = int(0.9 * span / (frames - 1)) if frames > 1 and span > 0 else _FALLBACK_FRAME_NS
    rec = recording
    if rec is None:
        rec = rr.RecordingStream(APPLICATION_ID)
        sinks = [rr.FileSink(str(rrd_path))] if rrd_path is not None else []
        if spawn:
            rr.spawn(connect=False, recording=rec)  # starts a viewer listening on the default port
            sinks.append(rr.GrpcSink())
        if sinks:
            rec.set_sinks(*sinks)
    log = _Logger(rec, entity_prefix, frame_ns, force_scale, pose_scale, pose_offset, tool_radius, recorded.get("instruments"))
    handlers = {"mesh": log.mesh, "points": log.points, "diagnostics": log.diagnostics}
    per_instrument = {"pose": log.pose, "wrench": log.wrench, "jaw": log.jaw}
    meter = _Progress(total, progress)
    done = 0
    for topic, _, t_ns, data in read_messages(mcap_path, topics=wanted):
        role = roles[topic]
        if role in per_instrument:
            per_instrument[role](t_ns, data, _instrument(topic))
        else:
            handlers[role](t_ns, data)
        done += 1
        if done % 256 == 0:
            meter.tick(done)
    log.send_wrench_scalars()
    rec.flush()
    if progress:
        note = " (recording cut short: read up to its last complete chunk)" if info["truncated"] else ""
        skipped = f", {log.skipped_frames} surface frames without matching topology" if log.skipped_frames else ""
        _log.info(f"view: {done}/{total} messages{skipped}{note}")
    return rec


def _node_parameters(path) -> dict:
    """The node parameters a session stored (metadata record "gfem", values as Python literals)."""
    raw = read_metadata(path).get(SESSION_METADATA, {})
    out = {}

    def value(key):
        try:
            return ast.literal_eval(raw[key])
        except (KeyError, ValueError, SyntaxError):
            return None

    for key in ("pose_scale", "pose_offset"):
        if value(key) is not None:
            out[key] = value(key)
    names = value("instruments") or (["tool"] if "tool_radius" in raw else [])
    # Each instrument's size, so its sphere and jaws are drawn to scale (the node's <name>_* parameters).
    out["instruments"] = {n: {k: value(f"{n}_{k}") for k in ("radius", "jaw_length") if value(f"{n}_{k}") is not None}
                          for n in names}
    return out


def _session_source(path: str) -> str | None:
    """What to convert for the file Rerun offers, or None if it is not a gfem session.

    Rerun 0.41 never offers an external importer a file it reads natively (.mcap among them:
    re_importer/src/import_file.rs), so this sees a session as an MCAP under another name, or as the
    `metadata.yaml` of a rosbag2 folder (`rerun BAG_FOLDER/` offers every file in it): the folder.
    """
    if os.path.basename(path) == "metadata.yaml":
        source = os.path.dirname(os.path.abspath(path))
        try:
            with open(path, encoding="utf-8") as f:
                info = yaml.safe_load(f)["rosbag2_bagfile_information"]
            if info["storage_identifier"] != "mcap":
                return None
        except (OSError, UnicodeDecodeError, yaml.YAMLError, TypeError, KeyError):
            return None
    else:
        source = path
        try:
            with open(path, "rb") as f:
                if f.read(8) != MCAP_MAGIC:
                    return None
        except OSError:
            return None
    try:
        topics = summary(source)["topics"]
    except (OSError, ValueError, KeyError):
        return None
    # Worth a conversion only where it adds what Rerun does not draw by itself.
    drawn = any(_role(t, v["type"]) in ("mesh", "points", "wrench", "diagnostics") for t, v in topics.items())
    return source if drawn else None


def rerun_loader_main(argv=None) -> int:
    """Rerun external importer (`rerun-importer-gfem`, or the older `rerun-loader-gfem` name that
    Rerun 0.41 still finds with a deprecation warning): Rerun calls it with the file path and
    --application-id, --recording-id, --entity-path-prefix, --static/--timeless, --time_* ...;
    it streams an .rrd to stdout, or exits with Rerun's "incompatible" code (66) for other files."""
    parser = argparse.ArgumentParser(prog="rerun-importer-gfem", description=rerun_loader_main.__doc__)
    parser.add_argument("filepath")
    parser.add_argument("--application-id")
    parser.add_argument("--opened-application-id")
    parser.add_argument("--recording-id")
    parser.add_argument("--opened-recording-id")
    parser.add_argument("--entity-path-prefix", default="")
    # A session is its own time series on "ros_time": the time/static flags, meant for one-shot
    # files logged at the viewer's current time, are accepted and not applied.
    parser.add_argument("--static", "--timeless", action="store_true")
    args, _unknown = parser.parse_known_args(argv)  # Rerun may add flags; never fail on them
    source = _session_source(args.filepath) if os.path.isfile(args.filepath) else None
    if source is None:
        return rr.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE
    # The viewer's recording id: the data joins what its builtin MCAP importer shows of the file.
    rec = rr.RecordingStream(args.application_id or APPLICATION_ID, recording_id=args.recording_id)
    rec.stdout()
    to_rerun(source, progress=False, recording=rec, entity_prefix=args.entity_path_prefix or "")
    rec.flush()
    return 0


if __name__ == "__main__":
    sys.exit(rerun_loader_main())
