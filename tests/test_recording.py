"""gfem_ros.recording: MCAP files as rosbag2 Jazzy writes them, read back by mcap's own reader and
by mcap_ros2's decoder (from the stored schema text alone), a SIGKILLed recorder, a full disk."""

import ctypes
import errno
import io
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
import yaml

import gfem_ros.recording as recording
from gfem_ros.recording import metadata, reader, writer
from gfem_ros.recording import McapRecorder, message_definition, read_messages, RecordingError, summary
import msg_adapters as adapt

POSE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
MESH_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
T0 = 1_700_000_000_000_000_000  # log times [ns since the epoch]
QOS_KEYS = [
    "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
    "liveliness_lease_duration", "avoid_ros_namespace_conventions",
]
INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _pose(i):
    return serialize_message(adapt.pose_stamped_msg([0.01 * i, -0.02 * i, 0.5], [0, 0, np.sin(0.1), np.cos(0.1)], 1.0 + i * 1e-3, "world"))


def _wrench(i):
    return serialize_message(adapt.wrench_stamped_msg([0.1 * i, 0.2, -0.3], [0.0, 0.01 * i, 0.0], 1.0 + i * 1e-3, "tool"))


def _mesh():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.1
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def _diagnostics():
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(name="gfem: simulation", level=DiagnosticStatus.OK, message="ok",
                                   values=[KeyValue(key="step_ms_median", value="1.25"), KeyValue(key="damaged_edges", value="7")])]
    return serialize_message(msg)


def _write_session(path, **kwargs):
    """Poses, wrenches, a mesh and diagnostics; returns {topic: [(log_ns, bytes)]} as written."""
    V, F = _mesh()
    written = {"/tool/measured_cp": [], "/tool/contact_wrench": [], "/surface_mesh": [], "/diagnostics": []}
    with McapRecorder(path, **kwargs) as rec:
        rec.add_topic("tool/measured_cp", "geometry_msgs/msg/PoseStamped", POSE_QOS)
        rec.add_topic("tool/contact_wrench", "geometry_msgs/msg/WrenchStamped", QoSProfile(depth=10))
        rec.add_topic("surface_mesh", "shape_msgs/msg/Mesh", MESH_QOS)
        rec.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", 10)
        for topic, data, t in [("/surface_mesh", adapt.mesh_cdr(V, F), T0), ("/diagnostics", _diagnostics(), T0 + 5)]:
            rec.write(topic, data, t)
            written[topic].append((t, data))
        for i in range(50):
            t = T0 + i * 1_000_000
            for topic, data in (("/tool/measured_cp", _pose(i)), ("/tool/contact_wrench", _wrench(i))):
                rec.write(topic, data, t, publish_time_ns=t - 1000)
                written[topic].append((t, data))
    return written


# -- (a) the file as rosbag2 writes it, read by two independent readers -----------------------------
def test_mcap_reader_gets_the_bytes_and_the_rosbag2_fields(tmp_path):
    path = tmp_path / "s.mcap"
    written = _write_session(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "ros2" and header.library == recording.LIBRARY
        got = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert schema.data.decode() == message_definition(schema.name)
            got.setdefault(channel.topic, []).append((message.log_time, message.data))
            if channel.topic == "/tool/measured_cp":
                assert message.publish_time == message.log_time - 1000 and message.sequence == 0
        assert got == written  # bytes, times and order
        s = reader.get_summary()
        types = {s.schemas[c.schema_id].name for c in s.channels.values()}
        assert types == {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped",
                         "shape_msgs/msg/Mesh", "diagnostic_msgs/msg/DiagnosticArray"}
        for c in s.channels.values():
            assert set(c.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            profiles = yaml.safe_load(c.metadata["offered_qos_profiles"])
            assert len(profiles) == 1 and list(profiles[0]) == QOS_KEYS
            json_path = Path(os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep)[0])
            pkg, _, name = s.schemas[c.schema_id].name.split("/")
            hashes = json.loads((json_path / "share" / pkg / "msg" / f"{name}.json").read_text())["type_hashes"]
            assert c.metadata["topic_type_hash"] == hashes[0]["hash_string"] and hashes[0]["hash_string"].startswith("RIHS01_")
        by_topic = {c.topic: yaml.safe_load(c.metadata["offered_qos_profiles"])[0] for c in s.channels.values()}
        assert by_topic["/tool/measured_cp"] == {
            "history": "keep_last", "depth": 1, "reliability": "best_effort", "durability": "volatile",
            "deadline": INFINITE, "lifespan": INFINITE, "liveliness": "automatic",
            "liveliness_lease_duration": INFINITE, "avoid_ros_namespace_conventions": False,
        }
        assert by_topic["/surface_mesh"]["durability"] == "transient_local"
        assert by_topic["/diagnostics"]["reliability"] == "reliable" and by_topic["/diagnostics"]["depth"] == 10
        # The embedded bag metadata, written on close (rosbag2's reader takes the last one).
        bag = [yaml.safe_load(m.metadata["serialized_metadata"]) for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(bag) == 1
        assert bag[-1]["version"] == 9 and bag[-1]["storage_identifier"] == "mcap" and bag[-1]["message_count"] == 102
        assert bag[-1]["ros_distro"] and bag[-1]["relative_file_paths"] == ["s.mcap"]


def test_mcap_ros2_decodes_from_the_stored_schema_text_alone(tmp_path):
    path = tmp_path / "s.mcap"
    _write_session(path)
    V, F = _mesh()
    seen = set()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            seen.add(channel.topic)
            if channel.topic == "/tool/measured_cp":
                i = round((message.log_time - T0) / 1e6)
                p, q = msg.pose.position, msg.pose.orientation
                assert (p.x, p.y, p.z) == pytest.approx((0.01 * i, -0.02 * i, 0.5))
                assert (q.z, q.w) == pytest.approx((np.sin(0.1), np.cos(0.1)))
                assert msg.header.frame_id == "world" and msg.header.stamp.nanosec == round((i * 1e-3) * 1e9)
            elif channel.topic == "/tool/contact_wrench":
                i = round((message.log_time - T0) / 1e6)
                assert (msg.wrench.force.x, msg.wrench.force.z, msg.wrench.torque.y) == pytest.approx((0.1 * i, -0.3, 0.01 * i))
                assert msg.header.frame_id == "tool"
            elif channel.topic == "/surface_mesh":
                assert np.array([t.vertex_indices for t in msg.triangles]).tolist() == F.tolist()
                assert np.array([(v.x, v.y, v.z) for v in msg.vertices]) == pytest.approx(V)
            else:
                (status,) = msg.status
                assert status.name == "gfem: simulation"
                assert {kv.key: kv.value for kv in status.values} == {"step_ms_median": "1.25", "damaged_edges": "7"}
    assert seen == {"/tool/measured_cp", "/tool/contact_wrench", "/surface_mesh", "/diagnostics"}


@pytest.mark.skipif(not (Path(sys.prefix) / "bin" / "rerun").exists(), reason="no rerun CLI in this environment")
def test_rerun_decodes_the_file_natively(tmp_path):
    """A third reader: Rerun's own MCAP importer (Rust, ros2msg reflection) parses the schemas."""
    from rerun.chunk import RrdReader

    path, rrd = tmp_path / "s.mcap", tmp_path / "native.rrd"
    _write_session(path)
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "rerun"), "mcap", "convert", str(path), "-o", str(rrd)],
                         capture_output=True, timeout=120)
    assert run.returncode == 0, run.stderr.decode()[-2000:]
    decoded = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":message") or name == "InstancePoses3D:translations":
                decoded.setdefault((chunk.entity_path, name), []).extend(batch.column(name).to_pylist())
    wrenches = decoded[("/tool/contact_wrench", "geometry_msgs.msg.WrenchStamped:message")]
    assert [w[0]["wrench"]["force"]["x"] for w in wrenches] == pytest.approx([0.1 * i for i in range(50)])
    (mesh,) = decoded[("/surface_mesh", "shape_msgs.msg.Mesh:message")]
    assert [t["vertex_indices"] for t in mesh[0]["triangles"]] == _mesh()[1].tolist()
    (status,) = decoded[("/diagnostics", "diagnostic_msgs.msg.DiagnosticArray:message")][0][0]["status"]
    assert status["name"] == "gfem: simulation" and status["values"][0] == {"key": "step_ms_median", "value": "1.25"}
    poses = decoded[("/tool/measured_cp", "InstancePoses3D:translations")]  # PoseStamped: drawn natively
    assert len(poses) == 50 and poses[7][0] == pytest.approx([0.07, -0.14, 0.5])


def _opens_with_rosbags(file) -> bool:
    """rosbags (a reader many ROS users open bags with, independent of mcap and rosbag2) opens the
    file on its own and deserialises every message with its Jazzy type store."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        with Reader(file) as bag:
            for connection, _, data in bag.messages():
                store.deserialize_cdr(data, connection.msgtype)
    except Exception:  # noqa: BLE001 - any failure to open or decode is "does not open"
        return False
    return True


def _complete_for_standard_readers(file) -> bool:
    """mcap's reader finds the summary, rosbags opens it, and `rerun mcap check` (where installed)
    passes."""
    from mcap.exceptions import McapError

    with open(file, "rb") as fh:
        try:
            s = make_reader(fh).get_summary()
        except (McapError, ValueError):  # a cut file: the end is no footer
            return False
    if not _opens_with_rosbags(file):
        return False
    rerun = Path(sys.prefix) / "bin" / "rerun"
    checked = not rerun.exists() or subprocess.run([str(rerun), "mcap", "check", str(file)], capture_output=True,
                                                   timeout=60).returncode == 0
    return s is not None and s.statistics is not None and checked


def test_split_bag_pieces_are_complete_and_recover_completes_a_cut_one(tmp_path, rng):
    from gfem_ros.recording.recover import recover

    bag = tmp_path / "bag"
    written = [_wrench(i) for i in range(35)]  # (rclpy's CDR padding is whatever its buffer held)
    with McapRecorder(bag, layout="rosbag2", split_seconds=1.0) as rec:
        rec.add_metadata("gfem", {"scene": "'block'"})
        rec.add_topic("tool/contact_wrench", "geometry_msgs/msg/WrenchStamped", QoSProfile(depth=10))
        for i, data in enumerate(written):  # 3.5 s of log time: pieces of 10, 10, 10, 5
            rec.write("/tool/contact_wrench", data, T0 + i * 100_000_000)
    pieces = sorted(bag.glob("*.mcap"))
    assert [p.name for p in pieces] == [f"bag_{k}.mcap" for k in range(4)]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [p.name for p in pieces] and [f["message_count"] for f in info["files"]] == [10, 10, 10, 5]
    assert [f["starting_time"]["nanoseconds_since_epoch"] for f in info["files"]] == [T0 + k * 1_000_000_000 for k in range(4)]
    for p in pieces:  # each one complete on its own, with the schema, channel and metadata again
        assert _complete_for_standard_readers(p) and reader.read_metadata(p)["gfem"] == {"scene": "'block'"}
    everything = list(read_messages(bag))
    assert [d for _, _, _, d in everything] == written
    # Cut the last piece anywhere past its header, as a SIGKILL leaves it: recover completes it
    # with every message up to the cut, and rewrites metadata.yaml from the pieces.
    last, original = pieces[-1], pieces[-1].read_bytes()
    for cut in rng.integers(100, len(original) - 1, size=5):
        last.write_bytes(original[:cut])
        kept = list(read_messages(bag))
        assert summary(bag)["truncated"] and not _complete_for_standard_readers(last)
        report = recover(bag)
        assert [f["truncated"] for f in report["files"]] == [False, False, False, True]
        assert _complete_for_standard_readers(last) and list(read_messages(bag)) == kept
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["message_count"] == len(kept) and info["relative_file_paths"] == [p.name for p in pieces]
        assert info["topics_with_message_count"][0]["topic_metadata"]["type"] == "geometry_msgs/msg/WrenchStamped"
    assert recover(bag)["files"][-1]["truncated"] is False  # a complete file is left as it is
    with pytest.raises(ValueError, match="rosbag2"):
        McapRecorder(tmp_path / "one.mcap", split_seconds=1.0)


def _write_tf(path, count=5):
    """A /tf stream (world -> tool) as the node records it; returns the translations."""
    from gfem_ros.topics import TF, TF_QOS, TF_TYPE

    moves = [[0.01 * i, -0.02, 0.005] for i in range(count)]
    with McapRecorder(path) as rec:
        rec.add_topic(TF, TF_TYPE, TF_QOS)
        for i, p in enumerate(moves):
            t = T0 + i * 1_000_000
            rec.write(TF, adapt.tf_message_cdr([("world", "tool", p, [0.0, 0.0, 0.6, 0.8])], 1e-9 * t), t)
    return moves


def test_tf_is_recorded_as_rosbag2_would_with_the_real_type_hash(tmp_path):
    """tf2_msgs is not in the pinned wheels: its definition ships with gfem. mcap_ros2 decodes
    the bytes from the stored schema alone, and the stored hash is rosidl's for that definition
    (the same computation gives the wheels' own hash for geometry_msgs/TransformStamped)."""
    from rosidl_generator_type_description import calculate_type_hash

    path = tmp_path / "tf.mcap"
    moves = _write_tf(path)
    with open(path, "rb") as fh:
        decoded = [(ch, m) for _, ch, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(decoded) == len(moves)
    for (channel, msg), p in zip(decoded, moves):
        (t,) = msg.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("world", "tool")
        assert [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z] == p
        assert [t.transform.rotation.z, t.transform.rotation.w] == [0.6, 0.8]
    shipped = json.loads((Path(metadata.__file__).parent / "definitions/tf2_msgs/msg/TFMessage.json").read_text())
    assert calculate_type_hash(shipped["type_description_msg"]) == metadata.type_hash("tf2_msgs/msg/TFMessage")
    assert channel.metadata["topic_type_hash"] == metadata.type_hash("tf2_msgs/msg/TFMessage")
    wheel = json.loads((Path(sys.prefix) / "share/geometry_msgs/msg/TransformStamped.json").read_text())
    assert calculate_type_hash(wheel["type_description_msg"]) == metadata.type_hash("geometry_msgs/msg/TransformStamped")
    assert adapt.tf_message_from_cdr(adapt.tf_message_cdr([("a", "b", [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])], 2.5)) == [
        ("a", "b", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 2.5)]
    with pytest.raises(adapt.AdapterError, match="quaternion"):
        adapt.tf_message_cdr([("a", "b", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])])


@pytest.mark.skipif(not (Path(sys.prefix) / "bin" / "rerun").exists(), reason="no rerun CLI in this environment")
def test_rerun_draws_the_recorded_tf_natively(tmp_path):
    from rerun.chunk import RrdReader

    path, rrd = tmp_path / "tf.mcap", tmp_path / "tf.rrd"
    moves = _write_tf(path)
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "rerun"), "mcap", "convert", str(path), "-o", str(rrd)],
                         capture_output=True, timeout=120)
    assert run.returncode == 0, run.stderr.decode()[-2000:]
    got = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        for name in ("Transform3D:parent_frame", "Transform3D:child_frame", "Transform3D:translation"):
            if chunk.entity_path == "/tf" and name in batch.schema.names:
                got.setdefault(name, []).extend(batch.column(name).to_pylist())
    assert got["Transform3D:parent_frame"] == [["world"]] * len(moves) and got["Transform3D:child_frame"] == [["tool"]] * len(moves)
    assert np.allclose([t[0] for t in got["Transform3D:translation"]], moves)  # float32 in Rerun


@pytest.mark.skipif(not (Path(sys.prefix) / "bin" / "rerun").exists(), reason="no rerun CLI in this environment")
def test_what_rerun_draws_from_a_rosbag2_mcap_natively(tmp_path):
    """The evidence behind docs/viewers.md: Rerun 0.41's ROS 2 decoders turn PoseStamped,
    PointCloud2 and TFMessage into archetypes, but shape_msgs/Mesh, visualization_msgs/Marker
    (TRIANGLE_LIST, ARROW) and WrenchStamped only into reflected `:message` columns (nothing
    drawn). If this fails, Rerun learned a type, and the surface could be drawn from the file."""
    from rerun.chunk import RrdReader
    from visualization_msgs.msg import Marker

    from gfem_ros.topics import TF, TF_QOS, TF_TYPE

    V, F = _mesh()
    arrow = Marker(type=Marker.ARROW, action=Marker.ADD)
    arrow.header.frame_id = "tool"
    arrow.scale.x, arrow.scale.y, arrow.color.a = 0.002, 0.004, 1.0
    path, rrd = tmp_path / "types.mcap", tmp_path / "types.rrd"
    with McapRecorder(path) as rec:
        streams = {"/pose": ("geometry_msgs/msg/PoseStamped", _pose(0)),
                   "/points": ("sensor_msgs/msg/PointCloud2", adapt.pointcloud2_cdr(V, 1.0, "world")),
                   TF: (TF_TYPE, adapt.tf_message_cdr([("world", "tool", [0.0, 0.0, 0.01], [0.0, 0.0, 0.0, 1.0])], 1.0)),
                   "/mesh": ("shape_msgs/msg/Mesh", adapt.mesh_cdr(V, F)),
                   "/marker": ("visualization_msgs/msg/Marker", adapt.marker_cdr(V, F, stamp=1.0, frame_id="world")),
                   "/arrow": ("visualization_msgs/msg/Marker", serialize_message(arrow)),
                   "/wrench": ("geometry_msgs/msg/WrenchStamped", _wrench(1))}
        for topic, (type_name, data) in streams.items():
            rec.add_topic(topic, type_name, TF_QOS if topic == TF else QoSProfile(depth=10))
            rec.write(topic, data, T0)
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "rerun"), "mcap", "convert", str(path), "-o", str(rrd)],
                         capture_output=True, timeout=120)
    assert run.returncode == 0, run.stderr.decode()[-2000:]
    archetypes = {}
    for chunk in RrdReader(rrd).stream():
        names = chunk.to_record_batch().schema.names
        archetypes.setdefault(chunk.entity_path, set()).update(
            n.split(":")[0] for n in names if ":" in n and not n.startswith(("Mcap", "rerun.")))
    assert "InstancePoses3D" in archetypes["/pose"] and "Points3D" in archetypes["/points"] and "Transform3D" in archetypes[TF]
    for topic, type_name in (("/mesh", "shape_msgs.msg.Mesh"), ("/marker", "visualization_msgs.msg.Marker"),
                             ("/arrow", "visualization_msgs.msg.Marker"), ("/wrench", "geometry_msgs.msg.WrenchStamped")):
        assert archetypes[topic] == {type_name}, (topic, archetypes[topic])  # reflected, not drawn


@pytest.mark.parametrize("type_name", [
    "geometry_msgs/msg/PoseStamped", "shape_msgs/msg/Mesh", "sensor_msgs/msg/PointCloud2",
    "visualization_msgs/msg/Marker", "diagnostic_msgs/msg/DiagnosticArray", "geometry_msgs/msg/PolygonStamped",
])
def test_definition_text_holds_each_nested_type_once(type_name):
    text = message_definition(type_name)
    # rosbag2's layout: the root text, then "\n" + 80 '=' + "\nMSG: pkg/Type\n" + that type's text.
    parts = text.split("\n" + "=" * 80 + "\nMSG: ")
    nested = [p.split("\n", 1)[0] for p in parts[1:]]
    assert len(nested) == len(set(nested))
    # The closure equals the referenced types of the type description rosidl generated (.json).
    pkg, _, name = type_name.split("/")
    share = Path(os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep)[0]) / "share"
    doc = json.loads((share / pkg / "msg" / f"{name}.json").read_text())
    referenced = {d["type_name"].replace("/msg/", "/") for d in doc["type_description_msg"]["referenced_type_descriptions"]}
    assert set(nested) == referenced
    assert parts[0] == (share / pkg / "msg" / f"{name}.msg").read_text()


def test_definitions_found_without_ament_prefix_path(monkeypatch):
    expected = message_definition("geometry_msgs/msg/WrenchStamped")
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    for cached in (metadata._msg_text, metadata.message_definition, metadata.type_hash):
        cached.cache_clear()
    try:
        assert message_definition("geometry_msgs/msg/WrenchStamped") == expected  # from sys.prefix/share
        assert recording.type_hash("geometry_msgs/msg/WrenchStamped").startswith("RIHS01_")
    finally:
        for cached in (metadata._msg_text, metadata.message_definition, metadata.type_hash):
            cached.cache_clear()


def test_qos_names_are_rmws():
    lib = Path(sys.prefix) / "lib" / "librmw.so"
    if not lib.exists():
        pytest.skip("librmw.so not in this prefix")
    rmw = ctypes.CDLL(str(lib))
    for fn, value, ours in [
        ("rmw_qos_reliability_policy_to_str", ReliabilityPolicy.BEST_EFFORT, "best_effort"),
        ("rmw_qos_durability_policy_to_str", DurabilityPolicy.TRANSIENT_LOCAL, "transient_local"),
        ("rmw_qos_history_policy_to_str", 1, "keep_last"),
        ("rmw_qos_liveliness_policy_to_str", 1, "automatic"),
    ]:
        f = getattr(rmw, fn)
        f.restype = ctypes.c_char_p
        assert f(int(value)).decode() == ours
    qos = QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    (d,) = yaml.safe_load(recording.qos_profiles_yaml([qos]))
    assert (d["reliability"], d["durability"], d["history"], d["depth"]) == ("best_effort", "transient_local", "keep_last", 3)


def test_read_messages_and_summary_of_a_finished_file(tmp_path):
    path = tmp_path / "s.mcap"
    written = _write_session(path, compression="zstd")
    got = list(read_messages(path, topics=["tool/contact_wrench"]))
    assert [(t, d) for _, _, t, d in got] == written["/tool/contact_wrench"]
    assert {(topic, ty) for topic, ty, _, _ in got} == {("/tool/contact_wrench", "geometry_msgs/msg/WrenchStamped")}
    s = summary(path)
    assert not s["truncated"] and s["profile"] == "ros2" and s["message_count"] == 102
    assert s["topics"]["/tool/measured_cp"]["count"] == 50 and s["topics"]["/surface_mesh"]["type"] == "shape_msgs/msg/Mesh"
    assert (s["start_ns"], s["end_ns"]) == (T0, T0 + 49_000_000)


def test_summary_of_a_finished_file_comes_from_its_summary_section(tmp_path, monkeypatch):
    path = tmp_path / "s.mcap"
    _write_session(path)
    expected = summary(path)
    monkeypatch.setattr(reader, "_scan", lambda *a: pytest.fail("read the whole file"))
    assert summary(path) == expected


# -- (b) SIGKILL: the file reads back up to its last flushed chunk ---------------------------------
CHILD = textwrap.dedent("""
    import sys, time
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    import msg_adapters as adapt
    from gfem_ros.recording import McapRecorder
    rec = McapRecorder(sys.argv[1], chunk_seconds=float(sys.argv[2]))
    rec.add_topic("tool/measured_cp", "geometry_msgs/msg/PoseStamped", QoSProfile(depth=1))
    print("recording", flush=True)
    start = time.monotonic()
    for i in range(10**6):  # 1 kHz until killed
        rec.write("tool/measured_cp", serialize_message(adapt.pose_stamped_msg([i, 0, 0], [0, 0, 0, 1], 0.0)), time.time_ns())
        time.sleep(max(0.0, start + (i + 1) * 1e-3 - time.monotonic()))
""")


def test_sigkill_leaves_a_file_readable_up_to_its_last_chunk(tmp_path):
    path, chunk_seconds = tmp_path / "killed.mcap", 0.25
    env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH") or sys.prefix,
               PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(chunk_seconds)], stdout=subprocess.PIPE, env=env)
    try:
        assert child.stdout.readline().strip() == b"recording"
        time.sleep(1.5)
        killed_at = time.time_ns()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    with open(path, "rb") as f:  # no summary, no footer
        assert f.read()[-8:] != b"\x89MCAP0\r\n"
    got = list(read_messages(path))
    xs = [adapt.pose_from_msg(_deserialize_pose(d))[0][0] for _, _, _, d in got]
    assert xs == list(range(len(xs)))  # a gap-free prefix
    # Everything older than one flush interval (plus scheduling slack) made it to the file.
    assert got[-1][2] >= killed_at - int((chunk_seconds + 0.3) * 1e9)
    assert len(got) >= 1000
    print(f"{len(got)} messages, the last {(killed_at - got[-1][2]) / 1e6:.0f} ms before the kill")
    s = summary(path)
    assert s["truncated"] and s["message_count"] == len(got) and s["profile"] == "ros2"


def _deserialize_pose(data):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, PoseStamped)


def test_any_truncation_reads_back_a_prefix(tmp_path):
    path = tmp_path / "s.mcap"
    _write_session(path, chunk_size=2000)  # many small chunks
    full = path.read_bytes()
    everything = list(read_messages(path))
    assert len(everything) == 102
    cut, lengths = tmp_path / "cut.mcap", set()
    for n in list(range(0, 200, 7)) + list(range(200, len(full), max(1, len(full) // 60))):
        cut.write_bytes(full[:n])
        got = list(read_messages(cut))
        assert got == everything[: len(got)]
        assert summary(cut)["truncated"] and summary(cut)["message_count"] == len(got)
        lengths.add(len(got))
    assert len(lengths) > 5  # the cuts did land between chunks, not only before the first


# -- (c) close() after many concurrent writes: a summary mcap reads -------------------------------
def test_close_after_many_concurrent_writes_writes_the_summary(tmp_path):
    path = tmp_path / "many.mcap"
    per_thread, topics = 3000, ["a", "b", "c", "d"]
    payloads = [_wrench(i) for i in range(per_thread)]  # serialize once: rclpy's padding bytes vary
    with McapRecorder(path, chunk_size=64 * 1024, chunk_seconds=0.05) as rec:
        for t in topics:
            rec.add_topic(t, "geometry_msgs/msg/WrenchStamped", 10)

        def writer(k, topic):
            for i in range(per_thread):
                rec.write(topic, payloads[i], T0 + i * 1000 + k)

        threads = [threading.Thread(target=writer, args=(k, t)) for k, t in enumerate(topics)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    assert s.statistics.message_count == per_thread * len(topics) and s.statistics.chunk_count > 1
    by_topic = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
    assert by_topic == {f"/{t}": per_thread for t in topics}
    got = {}
    for topic, _, t, data in read_messages(path):
        got.setdefault(topic, []).append(data)
    assert all(got[f"/{t}"] == payloads for t in topics)  # each thread's order kept


def test_idle_recorder_flushes_on_time(tmp_path):
    path = tmp_path / "idle.mcap"
    rec = McapRecorder(path, chunk_seconds=0.1)
    try:
        rec.add_topic("tool/measured_cp", "geometry_msgs/msg/PoseStamped", POSE_QOS)
        rec.write("tool/measured_cp", _pose(1), T0)
        time.sleep(0.5)  # no further writes: the writer thread flushes by itself
        assert [d for _, _, _, d in read_messages(path)] == [_pose(1)]
    finally:
        rec.close()


# -- (d) rosbag2 layout ------------------------------------------------------------------------------
def test_rosbag2_folder_metadata_yaml(tmp_path):
    bag = tmp_path / "session_1"
    written = _write_session(bag, layout="rosbag2")
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "session_1_0.mcap"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time", "message_count",
                          "topics_with_message_count", "compression_format", "compression_mode",
                          "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["session_1_0.mcap"]
    assert info["message_count"] == sum(len(v) for v in written.values()) == 102
    assert info["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert info["duration"] == {"nanoseconds": 49_000_000}
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {k: len(v) for k, v in written.items()}
    for t in info["topics_with_message_count"]:
        meta = t["topic_metadata"]
        assert list(meta) == ["name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"]
        assert meta["serialization_format"] == "cdr" and list(meta["offered_qos_profiles"][0]) == QOS_KEYS
    (file,) = info["files"]
    assert file == {"path": "session_1_0.mcap", "starting_time": info["starting_time"],
                    "duration": info["duration"], "message_count": 102}
    assert (info["compression_format"], info["compression_mode"], info["custom_data"]) == ("", "", None)
    # The embedded copy matches the folder's, and the readers take the folder.
    with open(bag / "session_1_0.mcap", "rb") as f:
        *_, last = (m for m in make_reader(f).iter_metadata() if m.name == "rosbag2")
    assert yaml.safe_load(last.metadata["serialized_metadata"]) == info
    assert summary(bag)["message_count"] == 102
    assert len(list(read_messages(bag, topics="/surface_mesh"))) == 1


def test_metadata_records_round_trip_even_when_cut_short(tmp_path):
    path = tmp_path / "meta.mcap"
    with McapRecorder(path) as rec:
        rec.add_metadata("gfem", {"scene": "'block'", "pose_scale": "2.0"})
        rec.add_topic("a", "geometry_msgs/msg/PoseStamped", 1)
        rec.write("a", _pose(0), T0)
        with pytest.raises(TypeError):
            rec.add_metadata("bad", {"n": 1})
    meta = recording.read_metadata(path)
    assert meta["gfem"] == {"scene": "'block'", "pose_scale": "2.0"}
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["message_count"] == 1
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-100])  # no footer: read through, not from the index
    assert summary(cut)["truncated"] and recording.read_metadata(cut)["gfem"] == meta["gfem"]
    # A recorder killed before its first flush interval still left the metadata on disk.
    rec = McapRecorder(tmp_path / "early.mcap", chunk_seconds=60)
    try:
        rec.add_metadata("gfem", {"rate_hz": "100.0"})
        rec.flush()
        assert recording.read_metadata(tmp_path / "early.mcap") == {"gfem": {"rate_hz": "100.0"}}
    finally:
        rec.close()


def test_existing_outputs_are_not_overwritten(tmp_path):
    (tmp_path / "taken.mcap").write_bytes(b"x")
    with pytest.raises(FileExistsError):
        McapRecorder(tmp_path / "taken.mcap")
    with pytest.raises(FileExistsError):
        McapRecorder(tmp_path, layout="rosbag2")


def test_bad_use_is_refused(tmp_path):
    with McapRecorder(tmp_path / "x.mcap") as rec:
        with pytest.raises(ValueError, match="add_topic"):
            rec.write("nope", b"\x00\x01\x00\x00", T0)
        rec.add_topic("a", "geometry_msgs/msg/PoseStamped", 1)
        with pytest.raises(ValueError, match="already recorded"):
            rec.add_topic("/a", "geometry_msgs/msg/WrenchStamped", 1)
        with pytest.raises(ValueError, match="no package"):
            rec.add_topic("b", "not_a_pkg/msg/Thing", 1)
    with pytest.raises(ValueError, match="closed"):
        rec.write("a", _pose(0), T0)


# -- (e) a full disk -----------------------------------------------------------------------------------
class _FullAfter(io.RawIOBase):
    """A file that takes `room` bytes, then fails as a full disk does."""

    def __init__(self, room):
        self.room, self.pos = room, 0

    def writable(self):
        return True

    def write(self, b):
        if self.pos + len(b) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.pos += len(b)
        return len(b)

    def tell(self):
        return self.pos


def test_full_disk_raises_recording_error_naming_the_path(tmp_path, monkeypatch):
    monkeypatch.setattr(writer, "_open_output", lambda path: io.BufferedWriter(_FullAfter(20_000), 4096))
    path = tmp_path / "full.mcap"
    rec = McapRecorder(path, chunk_size=4096)
    rec.add_topic("tool/contact_wrench", "geometry_msgs/msg/WrenchStamped", 10)
    with pytest.raises(RecordingError, match="full.mcap.*disk full") as info:
        for i in range(10_000):
            rec.write("tool/contact_wrench", _wrench(i), T0 + i)
            if i % 100 == 99:
                rec.flush()
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    with pytest.raises(RecordingError):  # the recording stays stopped
        rec.write("tool/contact_wrench", _wrench(0), T0)
    rec.close()  # already reported: close only releases the file


def test_full_disk_while_idle_is_raised_by_close(tmp_path, monkeypatch):
    monkeypatch.setattr(writer, "_open_output", lambda path: io.BufferedWriter(_FullAfter(6000), 1024))
    rec = McapRecorder(tmp_path / "idle_full.mcap", chunk_seconds=0.05)
    rec.add_topic("tool/contact_wrench", "geometry_msgs/msg/WrenchStamped", 10)
    for i in range(200):
        rec.write("tool/contact_wrench", _wrench(i), T0 + i)
    time.sleep(0.3)  # the writer thread's timed flush hits the full disk
    assert isinstance(rec.error, RecordingError)
    with pytest.raises(RecordingError, match="disk full"):
        rec.close()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_dev_full_is_a_recording_error():
    with pytest.raises(RecordingError, match="/dev/full") as info:
        McapRecorder("/dev/full")  # the header is flushed at once: the kernel answers ENOSPC
    assert info.value.errno == errno.ENOSPC
