"""gfem_app.view with the real rerun-sdk 0.41: a recorded session to .rrd (read back with
rerun.chunk.RrdReader), the external importer protocol, and the rerun CLI calling the importer."""

import os
from pathlib import Path
import shutil
import socket
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import pyarrow as pa
import pytest
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rerun.chunk import RrdReader

from gfem_app.view import TIMELINE, rerun_loader_main, to_rerun
from gfem_ros.recording.writer import McapRecorder
import msg_adapters as adapt

T0 = 1_700_000_000_000_000_000
FRAME_NS, FRAMES = 100_000_000, 10  # 10 surface frames at 10 Hz
ROOT = Path(__file__).resolve().parents[1]
INCOMPATIBLE = 66  # rr.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE
TOPICS = [
    ("surface_mesh", "shape_msgs/msg/Mesh"),
    ("surface_points", "sensor_msgs/msg/PointCloud2"),
    ("tool/measured_cp", "geometry_msgs/msg/PoseStamped"),
    ("tool/contact_wrench", "geometry_msgs/msg/WrenchStamped"),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
]


def _surface():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.1
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def _frame(k):
    V, _ = _surface()
    return V + np.array([0.0, 0.0, -0.002 * k])  # the surface sinks a little each frame


def _force(i):
    return np.array([0.0, 0.1, -0.01 * i])


def _diag(step_ms, damaged):
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(name="gfem: simulation", level=DiagnosticStatus.OK, values=[
        KeyValue(key="step_ms_median", value=str(step_ms)), KeyValue(key="damaged_edges", value=str(damaged)),
        KeyValue(key="device", value="cpu")])]
    return serialize_message(msg)


def write_session(path, layout="file", topics=TOPICS, parameters=None):
    """A mesh, 10 point frames, 1 kHz poses and wrenches for 1 s, two diagnostics."""
    V, F = _surface()
    names = {t for t, _ in topics}
    with McapRecorder(path, layout=layout, chunk_size=16 * 1024) as rec:
        if parameters:  # as gfem_ros.recording.session records the node's parameters
            rec.add_metadata("gfem", {k: repr(v) for k, v in parameters.items()})
        for topic, type_name in topics:
            rec.add_topic(topic, type_name, QoSProfile(depth=1))
        if "surface_mesh" in names:
            rec.write("surface_mesh", adapt.mesh_cdr(V, F), T0)
        for i in range(FRAMES * FRAME_NS // 1_000_000):
            t = T0 + i * 1_000_000
            pose = adapt.pose_stamped_msg([0.001 * i, 0.0, 0.2], [0, 0, np.sin(0.2), np.cos(0.2)], t * 1e-9, "world")
            rec.write("tool/measured_cp", serialize_message(pose), t)
            if "tool/contact_wrench" in names:
                rec.write("tool/contact_wrench", serialize_message(adapt.wrench_stamped_msg(_force(i), [0, 0, 0], t * 1e-9, "tool")), t)
            if "surface_points" in names and (t - T0) % FRAME_NS == 0:
                rec.write("surface_points", adapt.pointcloud2_cdr(_frame((t - T0) // FRAME_NS), t * 1e-9, "world"), t)
            if "/diagnostics" in names and i in (0, 500):
                rec.write("/diagnostics", _diag(1.25 + i / 1000, i // 100), t)
    return path


def read_rrd(path):
    """{entity: {column: [values...], "t": [ns...]}}, rows of all chunks of the first recording."""
    out = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        rows = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            column = batch.column(name)
            if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
                column = column.cast("int64")  # ns; pyarrow's datetime would drop them
            values = column.to_pylist()
            rows.setdefault("t" if name == TIMELINE else name, []).extend(values)
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return write_session(tmp_path_factory.mktemp("view") / "session.mcap")


def test_to_rerun_logs_mesh_tool_and_wrench_for_every_frame(session, tmp_path, capsys):
    rrd = tmp_path / "out.rrd"
    to_rerun(session, rrd_path=rrd)
    data = read_rrd(rrd)
    frame_times = [T0 + k * FRAME_NS for k in range(FRAMES)]
    V, F = _surface()

    surface = data["/world/surface"]
    assert [f for f in surface["Mesh3D:triangle_indices"] if f is not None] == [F.tolist()]
    frames = {t: p for t, p in zip(surface["t"], surface["Mesh3D:vertex_positions"]) if p is not None}
    for k, t in enumerate(frame_times):  # every frame's vertices, at its own time
        assert np.allclose(frames[t], _frame(k), atol=1e-7)

    tool, arrows = data["/world/tool"], data["/world/tool/wrench"]
    assert "/world/tool/tip" in data
    for t in frame_times:  # a tool pose and a force arrow no older than one frame at every frame
        assert any(t - FRAME_NS < s <= t for s in tool["t"]) and any(t - FRAME_NS < s <= t for s in arrows["t"])
    assert len(tool["t"]) <= 2 * FRAMES  # subsampled, not the 1000 poses
    for t, translation, q in zip(tool["t"], tool["Transform3D:translation"], tool["Transform3D:quaternion"]):
        i = (t - T0) // 1_000_000
        assert np.allclose(translation, [[0.001 * i, 0.0, 0.2]]) and np.allclose(q, [[0, 0, np.sin(0.2), np.cos(0.2)]])
    for t, vectors, origins in zip(arrows["t"], arrows["Arrows3D:vectors"], arrows["Arrows3D:origins"]):
        i = (t - T0) // 1_000_000
        assert np.allclose(vectors, [_force(i) * 0.01]) and np.allclose(origins, [[0, 0, 0]])

    norm = data["/plots/wrench/force_norm"]  # every sample, not subsampled
    assert len(norm["t"]) == 1000
    assert np.allclose(np.ravel(norm["Scalars:scalars"]), [np.linalg.norm(_force(i)) for i in range(1000)])
    assert np.allclose(np.ravel(data["/plots/wrench/fz"]["Scalars:scalars"]), [_force(i)[2] for i in range(1000)])

    diag = "/diagnostics/gfem\\:\\ simulation"
    assert np.ravel(data[f"{diag}/step_ms_median"]["Scalars:scalars"]).tolist() == [1.25, 1.75]
    assert np.ravel(data[f"{diag}/damaged_edges"]["Scalars:scalars"]).tolist() == [0.0, 5.0]
    assert f"{diag}/device" not in data  # text values are not plotted
    assert all("log_time" not in cols for cols in data.values())  # only the session's clock
    assert "2013/2013 messages" in capsys.readouterr().err  # all of them, reported on stderr


def test_truncated_session_converts_up_to_its_last_chunk(session, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: int(session.stat().st_size * 0.6)])
    rrd = tmp_path / "cut.rrd"
    to_rerun(cut, rrd_path=rrd)
    data = read_rrd(rrd)
    assert "/world/surface" in data and 0 < len(data["/plots/wrench/force_norm"]["t"]) < 1000
    assert "cut short" in capsys.readouterr().err


def test_rosbag2_folder_and_the_nodes_pose_mapping(tmp_path):
    # Poses are the device's: drawn where the node put them, with its recorded pose_scale/offset.
    bag = write_session(tmp_path / "bag", layout="rosbag2", parameters={"pose_scale": 2.0, "pose_offset": [0.0, 0.0, 0.1]})
    rrd = tmp_path / "bag.rrd"
    to_rerun(bag, rrd_path=rrd, progress=False, entity_prefix="s1")
    tool = read_rrd(rrd)["/s1/world/tool"]
    i = (tool["t"][-1] - T0) // 1_000_000
    assert np.allclose(tool["Transform3D:translation"][-1], [[0.002 * i, 0.0, 0.5]])
    to_rerun(bag, rrd_path=rrd, progress=False, pose_scale=1.0, pose_offset=(0, 0, 0))  # the caller's word wins
    tool = read_rrd(rrd)["/world/tool"]
    assert np.allclose(tool["Transform3D:translation"][-1], [[0.001 * i, 0.0, 0.2]])


# -- the external importer ---------------------------------------------------------------------------
def _env():
    return dict(os.environ, AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH") or sys.prefix,
                PYTHONPATH=str(ROOT), RERUN_STRICT="0")


LOADER = "import sys; from gfem_app.view import rerun_loader_main; sys.exit(rerun_loader_main())"


def _run_loader(*args):
    return subprocess.run([sys.executable, "-c", LOADER, *map(str, args)], capture_output=True, env=_env(), timeout=60)


def test_loader_streams_an_rrd_to_stdout(session, tmp_path):
    # Rerun hands native .mcap files only to its own importer, so a session reaches this one under
    # another name (or as a bag folder's metadata.yaml, below).
    renamed = tmp_path / "session.gfem"
    shutil.copy(session, renamed)
    run = _run_loader(renamed, "--application-id", "gfem_test", "--recording-id", "rec-42",
                      "--opened-recording-id", "other", "--entity-path-prefix", "pre", "--static", "--timeless",
                      "--time_sequence", "frame=3", "--sequence", "frame=3", "--some-future-flag")
    assert run.returncode == 0, run.stderr.decode()
    assert run.stdout[:4] == b"RRF2" or len(run.stdout) > 1000
    rrd = tmp_path / "stdout.rrd"
    rrd.write_bytes(run.stdout)
    (entry,) = RrdReader(rrd).recordings()
    assert (entry.application_id, entry.recording_id) == ("gfem_test", "rec-42")
    data = read_rrd(rrd)
    assert {"/pre/world/surface", "/pre/world/tool", "/pre/world/tool/wrench"} <= set(data)
    assert len([p for p in data["/pre/world/surface"]["Mesh3D:vertex_positions"] if p is not None]) == FRAMES + 1


def test_loader_declines_other_files(tmp_path, capfd):
    text = tmp_path / "notes.txt"
    text.write_text("not a session\n")
    poses_only = write_session(tmp_path / "poses.bin", topics=[("tool/measured_cp", "geometry_msgs/msg/PoseStamped")])
    other_yaml = tmp_path / "metadata.yaml"
    other_yaml.write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
    for path in (text, poses_only, other_yaml, tmp_path / "missing.bin", tmp_path):
        # In process: declining must happen before anything is written to stdout.
        assert rerun_loader_main([str(path), "--recording-id", "r", "--static"]) == INCOMPATIBLE, path
        assert capfd.readouterr().out == ""
    run = _run_loader(text)  # and as a process: the exit status Rerun reads
    assert (run.returncode, run.stdout) == (INCOMPATIBLE, b"")


@pytest.mark.skipif(not (Path(sys.prefix) / "bin" / "rerun").exists(), reason="no rerun CLI in this environment")
def test_rerun_cli_runs_the_importer_on_a_bag_folder(tmp_path):
    bag = write_session(tmp_path / "bag", layout="rosbag2")
    bindir = tmp_path / "bin"
    bindir.mkdir()
    shim = bindir / "rerun-importer-gfem"  # what the console script installs
    shim.write_text(f"#!/bin/sh\nexec {sys.executable} -c '{LOADER}' \"$@\"\n")
    shim.chmod(0o755)
    with socket.socket() as s:  # a free port for the CLI's own gRPC server
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(_env(), PATH=f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}")
    out = tmp_path / "cli.rrd"
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "rerun"), str(bag), "--save", str(out), "--bind", "127.0.0.1",
                          "--port", str(port)], capture_output=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr.decode()[-2000:]
    entities = set(read_rrd(out))
    assert {"/surface_points", "/tool/measured_cp"} <= entities  # Rerun's own MCAP importer
    assert {"/world/surface", "/world/tool", "/world/tool/wrench"} <= entities  # and ours, same recording
    assert len(RrdReader(out).recordings()) == 1
