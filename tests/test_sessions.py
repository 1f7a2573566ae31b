"""Sessions end to end: the node records what it publishes, a killed node leaves a readable file,
the shipped bags replay to what they recorded (here and on another CPU), Rerun gets every frame,
and a bag drives a node."""

import json
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import perturbed
from test_node import SCENE, Device, start_node, wait_for

from gfem_ros.recording.reader import read_messages, summary
import msg_adapters as adapt

BAGS = sorted(Path(__file__).resolve().parents[1].joinpath("bags").glob("*.mcap"))


def test_node_records_what_it_publishes(ros, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "session.mcap"
    node, spinner = start_node(ros, record=str(path))
    dev = Device(ros, depth=0.002)
    try:
        wait_for(lambda: len(dev.points) > 5 and len(dev.wrenches) > 500, 60, "points and wrenches")
    finally:
        dev.close()
        spinner.shutdown()
        node.destroy_node()  # closes the recording
    info = summary(path)
    assert not info["truncated"] and info["profile"] == "ros2"
    with open(path, "rb") as fh:  # mcap's own reader, and mcap_ros2 decoding from the stored schemas
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = {}
        for schema, channel, message, ros_msg in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert "offered_qos_profiles" in channel.metadata
            decoded.setdefault(channel.topic, []).append((message.data, ros_msg))
    for topic in ("/tool/measured_cp", "/tool/contact_wrench", "/surface_mesh", "/surface_points", "/diagnostics",
                  "/gfem/step/tool_pose", "/gfem/step/wrench", "/tf"):
        assert decoded.get(topic), f"{topic} not recorded"
    # /tf: world -> tool at each step that took a new accepted pose (the renderer process takes the
    # 1 kHz stream; the step takes its latest), stamped with that pose (decoded from the stored schema).
    pose_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in decoded["/tool/measured_cp"]}
    for _, tf in decoded["/tf"]:
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("world", "tool") and (t.header.stamp.sec, t.header.stamp.nanosec) in pose_stamps
        assert [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z] == [0.0, 0.0, 0.003]
    assert 0 < len(decoded["/tf"]) <= min(node.stats["poses_received"], node.sim.steps), (len(decoded["/tf"]), node.stats)
    assert len({(t.transforms[0].header.stamp.sec, t.transforms[0].header.stamp.nanosec) for _, t in decoded["/tf"]}) == len(decoded["/tf"])
    # Every pose the renderer received is recorded (it accepted them all: the same pose each time).
    assert len(decoded["/tool/measured_cp"]) == node.stats["poses_received"] and node.stats["poses_rejected"] == 0
    # Received bytes are the recorded bytes (our CDR has zeroed padding, so exact equality holds).
    recorded_points = {data for data, _ in decoded["/surface_points"]}
    assert all(bytes(p) in recorded_points for p in dev.points)
    assert bytes(dev.meshes[-1]) in {data for data, _ in decoded["/surface_mesh"]}
    # The wrench messages the device got are among the recorded ones (decoded independently).
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec, m.wrench.force.z) for _, m in decoded["/tool/contact_wrench"]}
    got = [(m.header.stamp.sec, m.header.stamp.nanosec, m.wrench.force.z) for _, m in dev.wrenches]
    assert sum(g in recorded for g in got) == len(got)


def _recording_node(ros_env, path, stderr=subprocess.DEVNULL):
    return subprocess.Popen([sys.executable, "-m", "gfem_ros.node", "--ros-args", *sum((["-p", s] for s in SCENE), []),
                             "-p", f"record:={path}"], env=ros_env, stdout=subprocess.DEVNULL, stderr=stderr)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_a_stopped_node_leaves_a_readable_session(ros_env, tmp_path, sig):
    """...and SIGINT or SIGTERM stop it cleanly: exit code 0, and on stderr only its log lines
    (no "Failed to publish log message to rosout: publisher's context is invalid", no traceback)."""
    path = tmp_path / "session.mcap"
    err = open(tmp_path / "stderr.txt", "w+")  # a file, not a pipe nobody drains
    node = _recording_node(ros_env, path, stderr=err)
    try:
        wait_for(lambda: path.exists() and summary(path)["message_count"] > 20, 120, "a recording with messages")
        time.sleep(2.5)  # past a few 1 s chunk flushes
    finally:
        node.send_signal(sig)
        code = node.wait(timeout=30)
    if sig != signal.SIGKILL:
        stderr = (tmp_path / "stderr.txt").read_text()
        assert code == 0, stderr
        assert f"session recorded to {path}" in stderr, stderr
        for bad in ("rosout", "Failed", "Traceback", "ERROR", "Exception"):
            assert bad not in stderr, stderr
    info = summary(path)
    messages = list(read_messages(path))
    assert messages and len(messages) == info["message_count"]
    topics = {m[0] for m in messages}
    assert {"/diagnostics", "/surface_points", "/gfem/step/wrench"} <= topics
    if sig == signal.SIGKILL:
        assert info["truncated"], "no footer after SIGKILL: read up to the last chunk"
    else:
        assert not info["truncated"], f"{sig.name} finishes the file (summary and footer)"


@pytest.mark.parametrize("bag", BAGS, ids=[b.stem for b in BAGS])
def test_shipped_bag_replays_to_its_recording(bag):
    from gfem_ros.recording.session import replay

    result = replay(bag, progress=False)
    assert result["steps"] > 20 and result["surface_frames"] > 20
    # Same kernels, same inputs, same order on a CPU: the replay is deterministic. 1e-6 leaves
    # room for another CPU's instruction set (fused multiply-adds) without hiding a real change.
    assert result["wrench_max_relative_deviation"] <= 1e-6, result
    assert result["surface_max_deviation_m"] <= 1e-6, result
    assert result["topology_reproduced"], result
    # Every recorded cut carries its edges, and recomputing it on the replayed state agrees.
    assert result["cuts_with_recorded_edges"] == result["cuts"] and result["cut_edges_recomputed_differently"] == 0, result


def _record_cut_session(path, steps: int = 8, cut_at: int = 3):
    """A node session without the middleware: the block at 1k tets (as the shipped bags), a cut
    along its plane of nodes y = 0 (the cut bag's line), the surface recorded as the node does."""
    import gfem_sim
    from gfem_ros import parameters
    from gfem_ros.recording.session import SessionRecorder
    from gfem_ros.topics import MESH_QOS
    import msg_adapters as adapt
    from rclpy.qos import QoSProfile

    params = {spec.name: spec.default for spec in parameters.SPECS}
    params.update(resolution="1000", rate_hz=50.0)
    sim = parameters.simulation(params, gfem_sim.init("cpu"))
    recorder = SessionRecorder(path, params)
    recorder.add_topic("/surface_mesh", "shape_msgs/msg/Mesh", MESH_QOS)
    recorder.add_topic("/surface_points", "sensor_msgs/msg/PointCloud2", QoSProfile(depth=2))
    for k in range(steps):
        if k == cut_at:
            sim.cut([[-0.02, 0.0, 0.001], [0.0, 0.0, 0.001]])
        sim.set_tool_pose([0.02, 0.02, 0.02], [0.0, 0.0, 0.0, 1.0])
        report = sim.step()
        recorder.write_step(sim, report)
        vertices, triangles = sim.surface()
        if report.topology_changed:
            recorder.write("/surface_mesh", adapt.mesh_cdr(vertices, triangles))
        recorder.write("/surface_points", adapt.pointcloud2_cdr(vertices, report.time, "world"))
    recorder.close()
    return sim


@pytest.mark.parametrize("shift", [1e-12, 1e-7])
def test_a_cut_session_replays_its_topology_on_another_cpu(tmp_path, monkeypatch, shift):
    """Another CPU, simulated: the replay starts from rest positions moved by `shift` of the
    body's size. 1e-12 is rounding-sized (conftest.PERTURBATION): the cut's band decides every
    node on the cut plane the same way, so recomputing the cut agrees with the recording. 1e-7
    is 100 times the band: nodes on the plane change sides, the recomputed cut differs, and the
    replay says so, but applies the recorded edges, so the topology is the recorded one."""
    from gfem_ros import parameters
    from gfem_ros.recording.session import replay

    path = tmp_path / "cut.mcap"
    recorded = _record_cut_session(path)
    assert recorded.state.damaged_edge_count > 0
    build = parameters.simulation

    def other_cpu(params, device):  # the rest state replay starts from, as another CPU might round it
        sim = build(params, device)
        sim._rest.positions.assign(perturbed(sim.model.mesh.vertices, shift))
        sim.reset()
        return sim

    monkeypatch.setattr(parameters, "simulation", other_cpu)
    result = replay(path, progress=False)
    assert result["topology_reproduced"] and result["topologies"] == 1, result
    assert result["cuts"] == result["cuts_with_recorded_edges"] == 1, result
    if shift == 1e-12:
        assert result["cut_edges_recomputed_differently"] == 0, result
    else:
        assert result["cut_edges_recomputed_differently"] > 0, result


def test_shipped_bags_hold_their_motions():
    counts = {b.stem: summary(b)["topics"] for b in BAGS}
    assert set(counts) == {"palpate", "cut", "tear"}
    assert counts["cut"]["/gfem/step/cut"]["count"] >= 1 and counts["cut"]["/cut_line"]["count"] >= 1
    assert counts["cut"]["/gfem/step/cut_edges"]["count"] == counts["cut"]["/gfem/step/cut"]["count"]
    for name, topics in counts.items():
        assert topics["/tool/measured_cp"]["count"] > 1000, name  # a 1 kHz device stream
        assert topics["/surface_mesh"]["count"] >= 1
    assert counts["tear"]["/surface_mesh"]["count"] > 2, "the tear changes the topology"


def test_shipped_bag_in_rerun_has_mesh_tool_and_wrench_for_every_frame(tmp_path):
    from gfem_app.view import to_rerun
    from test_viewer import read_rrd

    bag = next(b for b in BAGS if b.stem == "palpate")
    rrd = tmp_path / "palpate.rrd"
    to_rerun(bag, rrd_path=rrd, progress=False)
    data = read_rrd(rrd)
    frames = [t for topic, _, t, _ in read_messages(bag) if topic == "/surface_points"]
    surface = data["/world/surface"]
    vertex_frames = [t for t, p in zip(surface["t"], surface["Mesh3D:vertex_positions"]) if p is not None]
    assert set(frames) <= set(vertex_frames)  # every points frame (and the mesh's own vertices)
    tool, arrows = data["/world/tool"]["t"], data["/world/tool/wrench"]["t"]
    gap = 0.2e9  # the node's points are 30 Hz; its tool pose and wrench are logged at least that often
    # While the device streams (the node starts before it and goes on after it stops):
    for t in (t for t in frames if min(tool) < t < max(tool)):
        assert any(t - gap < s <= t for s in tool) and any(t - gap < s <= t for s in arrows)


def test_a_bag_drives_a_live_node(ros, ros_env):
    """`gfem play`: the cut bag's device stream and cut line, into a fresh node."""
    node, spinner = start_node(ros, mesh_publish_hz=0.0, marker_hz=0.0)
    try:
        bag = next(b for b in BAGS if b.stem == "cut")
        # --restamp: the bag's stamps are days old, and the node refuses poses older than max_stamp_age.
        player = subprocess.run([sys.executable, "-m", "gfem_app.cli", "play", str(bag), "--rate", "2.0", "--restamp"],
                                env=ros_env, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr
        played = json.loads(player.stdout.strip().splitlines()[-1])
        assert played["restamped"] and 0.0 <= played["late_s"] <= played["max_late_s"]
        wait_for(lambda: node.stats["cuts_received"] >= 1, 10, "the bag's cut line")
        assert node.stats["poses_received"] > 100 and node.stats["poses_too_old"] == 0, node.stats
        stamp = node._pose[2]  # the last accepted pose's: the player's clock, not the bag's
        assert abs(stamp.sec + 1e-9 * stamp.nanosec - time.time()) < 30.0
        wait_for(lambda: node.sim.state.damaged_edge_count > 0, 10, "the cut applied")
    finally:
        spinner.shutdown()
        node.destroy_node()
    assert np.isfinite(node.sim.positions()).all()


def test_gfem_run_record_is_viewable_and_replays(tmp_path):
    """`gfem run --record`: the headless run as a session; replay re-runs it and compares."""
    from gfem_app.replay import replay
    from gfem_app.view import to_rerun
    from gfem_app.cli import run_scene
    from test_viewer import read_rrd

    path = tmp_path / "run.mcap"
    result = run_scene("block", steps=8, resolution=1000, device="cpu", tool="sphere", indent=0.001, progress=False, record=path)
    assert result["record"] == str(path) and not summary(path)["truncated"]
    again = replay(path, progress=False)
    assert again["steps"] == 8 and again["wrench_max_n"] > 0.0
    assert again["wrench_max_relative_deviation"] <= 1e-6 and again["surface_max_deviation_m"] <= 1e-6 and again["topology_reproduced"]
    to_rerun(path, rrd_path=tmp_path / "run.rrd", progress=False)
    data = read_rrd(tmp_path / "run.rrd")
    assert sum(p is not None for p in data["/world/surface"]["Mesh3D:vertex_positions"]) >= 8


def test_a_session_with_reset_cuts_anchors_rollbacks_and_changes_replays_exactly(ros, tmp_path):
    """Through the real node: a press that diverges (rollbacks), an anchor, a cut, a rate and a
    stiffness_every change, a save, a reset, then a cut on the fresh body. Every one of them is a
    step event, so the replay reproduces the session bit for bit and writes the same save."""
    import json

    import meshio
    import yaml
    from importlib import resources
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    from test_reliability import DIVERGING
    from test_sculpt_node import _sphere

    from gfem_ros.recording.session import replay
    from gfem_ros.topics import ANCHOR_QOS
    from visualization_msgs.msg import Marker

    scene = yaml.safe_load((resources.files("gfem_sim.scenes") / "block.yaml").read_text())
    scene["solver"].update({k: v for k, v in DIVERGING.items() if k != "newton_iterations"})
    scene_path = tmp_path / "diverging_block.yaml"
    scene_path.write_text(yaml.safe_dump(scene))
    path = tmp_path / "session.mcap"
    node, spinner = start_node(ros, scene=str(scene_path), newton_iterations=1, contact_smoothing=0.05, record=str(path),
                               mesh_publish_hz=10.0, marker_hz=0.0, export_dir=str(tmp_path / "saved"))
    dev = Device(ros, depth=0.004)
    anchors = dev.node.create_publisher(Marker, "anchor", ANCHOR_QOS)

    def call(service):
        client = dev.node.create_client(Trigger, f"gfem/{service}")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        wait_for(future.done, 60, f"the {service} service")
        assert future.result().success, future.result().message
        return future.result().message

    def steps_pass(n):
        k = node.sim.steps
        wait_for(lambda: node.sim.steps >= k + n, 60, f"{n} more steps")

    try:
        # The tool in contact first: the renderer process, which takes the device's poses for the
        # step, may start after a diverging step has already been rolled back on a loaded machine.
        wait_for(lambda: any(abs(m.wrench.force.z) > 0.0 for _, m in list(dev.wrenches)), 90, "the tool in contact")
        wait_for(lambda: node.stats["rollbacks"] > 0, 90, "a rollback")
        V = node.sim.model.mesh.vertices
        corner = V[np.argmax(V[:, 0] - V[:, 1] + 10 * V[:, 2])]  # a top-face node at x > 0, y < 0
        wait_for(lambda: anchors.get_subscription_count() > 0, 10, "the anchor subscription")
        anchors.publish(_sphere(7, corner, 0.004))
        wait_for(lambda: 7 in node.sim.attachments.anchors, 20, "the anchor")
        dev.cut_pub.publish(adapt.polygon_stamped_msg(np.array([[-0.03, 0.02, 0.001], [0.03, 0.02, 0.001]]), 0.0, "world"))
        wait_for(lambda: node.sim.state.damaged_edge_count > 0, 30, "the cut")
        assert node.set_parameters([Parameter("rate_hz", value=40.0), Parameter("stiffness_every", value=2)])[0].successful
        steps_pass(3)
        saved = json.loads(call("save"))
        steps_pass(2)
        call("reset")
        assert node.sim.state.damaged_edge_count == 0 and not node.sim.attachments.anchors
        dev.cut_pub.publish(adapt.polygon_stamped_msg(np.array([[-0.03, -0.02, 0.001], [0.03, -0.02, 0.001]]), 0.0, "world"))
        wait_for(lambda: node.sim.state.damaged_edge_count > 0, 30, "the cut after the reset")
        steps_pass(5)
    finally:
        dev.close()
        spinner.shutdown()
        node.destroy_node()
    rollbacks, dt = node.sim.rollbacks, node.sim.dt
    assert dt == 1.0 / 40.0 and node.sim.stiffness_every == 2

    result = replay(path, progress=False, export_dir=tmp_path / "replayed")
    assert result["resets"] == 1 and result["saves"] == 1 and result["cuts"] == 2, result
    assert result["rollbacks"] == rollbacks > 0, result
    assert result["wrench_max_n"] > 0.0 and result["topologies"] >= 3, result
    assert result["wrench_max_deviation_n"] == 0.0 and result["surface_max_deviation_m"] == 0.0, result
    assert result["topology_reproduced"] and result["cut_edges_recomputed_differently"] == 0, result
    again = meshio.read(tmp_path / "replayed" / Path(saved["tet_mesh"]).name)
    assert np.array_equal(again.points, meshio.read(saved["tet_mesh"]).points)  # the save, at the same step


def test_play_late_s_ignores_the_messages_it_skips(ros_env, tmp_path):
    """A session whose last input comes 0.3 s in and whose last message (an output, not played)
    5 s in: playing at speed 1 ends on time, so late_s is >= 0 and small, not -4.7 s."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message

    from gfem_ros.recording.player import play
    from gfem_ros.recording.writer import McapRecorder

    path = tmp_path / "session.mcap"
    t0 = time.time_ns()
    with McapRecorder(path) as rec:
        rec.add_topic("/tool/measured_cp", "geometry_msgs/msg/PoseStamped", QoSProfile(depth=1))
        rec.add_topic("/tool/contact_wrench", "geometry_msgs/msg/WrenchStamped", QoSProfile(depth=10))
        for k in range(31):
            rec.write("/tool/measured_cp", serialize_message(PoseStamped()), t0 + k * 10_000_000)
        rec.write("/tool/contact_wrench", serialize_message(adapt.wrench_stamped_msg(np.zeros(3), np.zeros(3), 0.0, "tool")),
                  t0 + 5_000_000_000)
    result = play(path, progress=False)
    assert result["messages"] == 31 and result["topics"] == ["/tool/measured_cp"]
    # Sleeping until each message is due makes lateness >= 0; a 2-core CI machine may add tens of ms.
    assert 0.0 <= result["late_s"] <= result["max_late_s"] < 0.5, result


@pytest.mark.parametrize("seed", [1, 2])
def test_a_split_session_killed_at_a_random_time_leaves_complete_pieces(ros_env, tmp_path, seed):
    """record_split_s:=1: SIGKILL at a random time. Every finished piece opens with standard
    readers as it is (mcap's summary, `rerun mcap check`) and metadata.yaml lists them; only the
    last one (under 1 s of messages) needs `gfem recover`, which keeps every message in it."""
    import yaml
    from test_recording import _complete_for_standard_readers

    bag = tmp_path / "session"
    node = subprocess.Popen([sys.executable, "-m", "gfem_ros.node", "--ros-args", *sum((["-p", s] for s in SCENE), []),
                             "-p", f"record:={bag}", "-p", "record_layout:=rosbag2", "-p", "record_split_s:=1.0"],
                            env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: (bag / "session_1.mcap").exists(), 120, "a first split")
        time.sleep(np.random.default_rng(seed).uniform(0.0, 3.0))
    finally:
        node.kill()
        node.wait(timeout=30)
    pieces = sorted(bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    finished, last = pieces[:-1], pieces[-1]
    assert finished and all(_complete_for_standard_readers(p) for p in finished)
    listed = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["relative_file_paths"]
    assert listed[:len(finished)] == [p.name for p in finished]  # written at the last split
    assert not _complete_for_standard_readers(last) and summary(last)["truncated"], "the open piece, cut by the kill"
    before = list(read_messages(bag))
    recovered = subprocess.run([sys.executable, "-m", "gfem_app.cli", "recover", str(bag)], env=ros_env,
                               capture_output=True, text=True, timeout=120)
    assert recovered.returncode == 0, recovered.stderr
    assert all(_complete_for_standard_readers(p) for p in pieces)
    assert list(read_messages(bag)) == before and summary(bag)["message_count"] == len(before)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [p.name for p in pieces] and info["message_count"] == len(before)
    span = info["files"][-1]["duration"]["nanoseconds"]
    assert span < 1_000_000_000, "the last piece holds less than record_split_s of messages"
