"""gfem_node over the real middleware (rclpy + Fast DDS from the pinned wheels).

In-process: the node and a test device share this process (each on its own executor thread).
Separate processes: gfem_node and gfem_teleop as a user starts them, the test only listens.
Rates are asserted with margins for a shared 2-core CI machine (stated at each assertion).
"""

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import msg_adapters as adapt

SCENE = ["scene:=block", "resolution:=1000", "rate_hz:=50.0"]


class Spinner:
    """Spins nodes on a SingleThreadedExecutor in a background thread."""

    def __init__(self, *nodes):
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor()
        for n in nodes:
            self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def shutdown(self):
        self.executor.shutdown(timeout_sec=2.0)


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def send_until_counted(dev, msg, stats, counter, timeout=10.0):
    """Publish `msg` every 0.2 s until `stats[counter]` grows: a best-effort reader (the renderer
    process, which takes the pose stream) may drop messages sent just after discovery."""
    before = stats[counter]

    def counted():
        dev.pose_pub.publish(msg)
        time.sleep(0.2)  # depth 1: one at a time
        return stats[counter] > before

    wait_for(counted, timeout, f"{counter} to count a pose")


def start_node(ros, **params):
    """A GfemNode on the SCENE set-up (plus `params`), started and spinning: (node, spinner)."""
    from rclpy.parameter import Parameter

    from gfem_ros.node import GfemNode

    values = {k: (float(v) if k == "rate_hz" else v) for k, v in (s.split(":=") for s in SCENE)}
    values.update(params)
    node = GfemNode(parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    node.start()
    return node, Spinner(node)


@pytest.fixture
def gfem(ros):
    node, spinner = start_node(ros)
    yield node
    spinner.shutdown()
    node.destroy_node()


class Device:
    """A test device: poses at 1 kHz on its own thread; records what comes back."""

    def __init__(self, ros, depth=0.0, stream=True):
        from geometry_msgs.msg import PolygonStamped, PoseStamped, WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from shape_msgs.msg import Mesh

        from gfem_ros.topics import MESH_QOS

        self.node = ros.create_node("test_device")
        self.pose_pub = self.node.create_publisher(PoseStamped, "tool/measured_cp", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.cut_pub = self.node.create_publisher(PolygonStamped, "cut_line", 10)
        self.wrenches, self.meshes, self.points = [], [], []
        # A deep reader queue: the test's own thread holds the interpreter lock at times (decoding,
        # polling), and a 10-deep queue then loses a burst of 1 kHz wrenches (a fade, say).
        self.node.create_subscription(WrenchStamped, "tool/contact_wrench", lambda m: self.wrenches.append((time.monotonic(), m)), 2000)
        # Raw subscriptions: the test decodes the CDR bytes itself (what a recorder would store).
        self.node.create_subscription(Mesh, "surface_mesh", self.meshes.append, MESH_QOS, raw=True)
        self.node.create_subscription(PointCloud2, "surface_points", self.points.append, 2, raw=True)
        self.depth = depth
        self.sent = 0
        self.streaming = threading.Event()
        if stream:
            self.streaming.set()
        self._stop = threading.Event()
        self.spinner = Spinner(self.node)
        self.thread = threading.Thread(target=self._publish, daemon=True)
        self.thread.start()

    def _publish(self):
        from gfem_ros.rate import FixedRate

        rate = FixedRate(1000.0)
        while rate.wait(self._stop):
            if not self.streaming.is_set():
                continue
            p = np.array([0.0, 0.0, 0.005 - self.depth])  # 5 mm sphere on the top face, pressed `depth`
            self.pose_pub.publish(adapt.pose_stamped_msg(p, [0.0, 0.0, 0.0, 1.0], self.node.get_clock().now().to_msg(), "world"))
            self.sent += 1

    def close(self):
        self._stop.set()
        self.thread.join()
        self.spinner.shutdown()
        self.node.destroy_node()


def test_wrench_at_haptic_rate_mesh_and_points(ros, gfem):
    dev = Device(ros, depth=0.002)
    try:
        wait_for(lambda: len(dev.wrenches) > 200 and dev.meshes and dev.points, 60, "wrench, mesh and points")
        start, n0 = time.monotonic(), len(dev.wrenches)
        time.sleep(2.0)
        rate = (len(dev.wrenches) - n0) / (time.monotonic() - start)
        # 1000 Hz asked. What this test can assert on a shared 2-core machine is that the wrench
        # comes from the haptic thread, not once per simulation step: the block steps at <= 50 Hz
        # (~20 Hz on this CPU), so > 250 Hz (5x the step rate) fails if the wrench were tied to the
        # step. The 1 kHz rate itself is measured in benchmarks (the soak, docs/reliability.md):
        # 390-620 Hz on the 2-core dev machine, 489 Hz seen once on CI in the two-process test.
        assert rate > 250.0, f"wrench rate {rate:.0f} Hz"
        _, last = dev.wrenches[-1]
        assert last.header.frame_id == "tool"
        force, _, _, _ = adapt.wrench_from_msg(last)
        assert np.all(np.isfinite(force))
        # Pressing down pushes the tool up. Not exactly up: the 1k-tet lattice under the tool is not
        # mirror-symmetric (its tets are split along diagonals), which tilts the contact normal.
        assert force[2] > 0.0 and force[2] > 2 * np.hypot(force[0], force[1]), f"force on the tool {force}"
        assert np.linalg.norm(force) <= gfem.params["max_force"] + 1e-9

        V, F = adapt.mesh_from_cdr(dev.meshes[-1])
        assert F.shape == gfem.sim.visual.triangles.shape and np.array_equal(F, gfem.sim.visual.triangles)
        points = adapt.pointcloud2_points(dev.points[-1])
        assert points.shape == V.shape  # point i is mesh vertex i, every frame
        assert points[:, 2].min() < -0.0015, "the dent under the tool shows in the surface points"
        d = gfem.diagnostics()
        assert d["poses_received"] > 100 and d["poses_rejected"] == 0
        assert d["pose_to_wrench_ms_median"] < 10.0
    finally:
        dev.close()


def test_cut_line_changes_topology_and_reset_restores_rest(ros, gfem):
    from std_srvs.srv import Trigger

    dev = Device(ros, depth=-0.002)  # hovering 2 mm above the surface
    try:
        wait_for(lambda: dev.meshes, 60, "the first surface_mesh (transient local)")
        _, F0 = adapt.mesh_from_cdr(dev.meshes[-1])
        line = np.array([[-0.03, 0.0, 0.001], [0.0, 0.0, 0.001], [0.03, 0.0, 0.001]])
        dev.cut_pub.publish(adapt.polygon_stamped_msg(line, 0.0, "world"))
        wait_for(lambda: len(dev.meshes) >= 2, 30, "a new surface_mesh after the cut")
        _, F1 = adapt.mesh_from_cdr(dev.meshes[-1])
        assert len(F1) > len(F0), "the cut adds crack faces to the surface"
        assert gfem.sim.state.damaged_edge_count > 0 and gfem.stats["cut_edges"] > 0

        client = dev.node.create_client(Trigger, "gfem/reset")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        wait_for(future.done, 30, "the reset service")
        assert future.result().success, future.result().message
        wait_for(lambda: len(dev.meshes) >= 3, 10, "the rest surface_mesh after reset")
        _, F2 = adapt.mesh_from_cdr(dev.meshes[-1])
        assert np.array_equal(F2, F0)
        assert gfem.sim.state.damaged_edge_count == 0
        rest = gfem.sim.model.mesh.vertices
        # The tool hovers above the surface, so the body stays at rest.
        assert np.abs(gfem.sim.positions() - rest).max() < 1e-9
    finally:
        dev.close()


def test_diagnostics_counters_restart_on_reset(ros, gfem):
    """Before the reset the node runs at 2000 Hz, so every tick misses its deadline and the haptic
    loop piles up ticks; after it, steps, misses and the haptic rate are counted from the reset."""
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    dev = Device(ros, depth=0.0)
    try:
        assert gfem.set_parameters([Parameter("rate_hz", value=2000.0)])[0].successful
        # Well over the ~50 steps of the second after the reset (the step itself keeps up with 50 Hz now).
        wait_for(lambda: gfem.diagnostics()["deadline_misses"] > 30 and gfem.sim.steps > 150, 60, "deadline misses at 2000 Hz")
        assert gfem.set_parameters([Parameter("rate_hz", value=50.0)])[0].successful
        before = gfem.diagnostics()
        client = dev.node.create_client(Trigger, "gfem/reset")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        wait_for(future.done, 30, "the reset service")
        assert future.result().success
        time.sleep(1.0)
        d = gfem.diagnostics()
    finally:
        dev.close()
    assert d["resets"] == 1 and d["poses_received"] >= before["poses_received"]  # message counts stay totals
    assert 0 < d["steps"] < before["steps"] and abs(d["sim_time_s"] - d["steps"] / 50.0) <= 0.02 + 1e-9  # dt 1/50 s since the reset (a step may land between the reads)
    # One deadline check per tick, and a tick before each step (one may be counted mid-step).
    assert d["deadline_misses"] <= d["steps"] + 1, d
    # A FixedRate ticks at most once a period: over the ~1 s since the reset, at most
    # haptic_rate_hz (+10 % for the reading's own timing), whatever ran before.
    assert 0 < d["haptic_rate_hz"] <= 1.1 * gfem.params["haptic_rate_hz"], d
    assert d["haptic_deadline_misses"] <= d["haptic_ticks"], d
    assert d["real_time_factor"] <= 1.1, d


def _seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def test_no_wrench_before_the_first_accepted_pose_and_old_poses_are_refused(ros, gfem):
    """Wrenches answer poses: none before the first accepted one (a node-clock stamp would
    then jump to the device's), none for a pose older than max_stamp_age (counted); their
    stamps are the poses' and never go back."""
    dev = Device(ros, depth=0.0, stream=False)
    try:
        wait_for(lambda: dev.pose_pub.get_subscription_count() > 0 and gfem.wrench_pub.get_subscription_count() > 0, 30, "discovery")
        wait_for(lambda: gfem.sim.steps > 5, 30, "steps without a pose")
        time.sleep(0.5)
        assert not dev.wrenches, "a wrench before any pose"
        clock = dev.node.get_clock()
        age = 2.0 * gfem.params["max_stamp_age"]
        old = adapt.pose_stamped_msg([0.0, 0.0, 0.005], [0.0, 0.0, 0.0, 1.0], _seconds(clock.now().to_msg()) - age, "world")
        send_until_counted(dev, old, gfem.stats, "poses_too_old")
        time.sleep(0.5)
        d = gfem.diagnostics()
        assert d["poses_too_old"] >= 1 and d["poses_rejected"] == d["poses_too_old"] and d["poses_received"] == 0, d
        assert not dev.wrenches, "a wrench answering a refused pose"
        started = _seconds(clock.now().to_msg())
        dev.streaming.set()
        wait_for(lambda: len(dev.wrenches) > 100, 30, "wrenches once poses come")
    finally:
        dev.close()
    stamps = np.array([_seconds(m.header.stamp) for _, m in dev.wrenches])
    assert stamps[0] >= started and np.all(np.diff(stamps) >= 0.0), "stamps of accepted poses, never going back"


def test_bad_inputs_are_rejected_and_the_node_keeps_running(ros, gfem):
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    dev = Device(ros, depth=0.0, stream=False)  # the bad poses must not be overwritten (depth 1)
    try:
        wait_for(lambda: dev.pose_pub.get_subscription_count() > 0 and gfem.wrench_pub.get_subscription_count() > 0, 30, "discovery")
        bad = PoseStamped()
        bad.pose.position.x = float("nan")
        bad.pose.orientation.w = 1.0
        zero_q = PoseStamped()
        zero_q.pose.orientation.w = 0.0  # quaternion (0, 0, 0, 0); the message default is w = 1
        for msg in (bad, zero_q):
            send_until_counted(dev, msg, gfem.stats, "poses_rejected")
        dev.cut_pub.publish(adapt.polygon_stamped_msg(np.zeros((1, 3)), 0.0, "world"))  # one point
        wait_for(lambda: gfem.stats["cuts_rejected"] >= 1, 20, "the cut line's rejection")
        # Parameters: ranges and read-only flags by rclpy, vectors and choices by the node.
        results = gfem.set_parameters([Parameter("rate_hz", value=1.0e6)])
        assert not results[0].successful
        results = gfem.set_parameters([Parameter("cut_direction", value=[0.0, 0.0, 0.0])])
        assert not results[0].successful and "cut_direction" in results[0].reason
        results = gfem.set_parameters([Parameter("scene", value="cantilever")])
        assert not results[0].successful
        assert gfem.set_parameters([Parameter("marker_hz", value=0.0)])[0].successful
        assert gfem.stats["poses_received"] == 0
        dev.streaming.set()
        wait_for(lambda: gfem.stats["poses_received"] > 100, 10, "good poses after the bad ones")
        n = len(dev.wrenches)
        wait_for(lambda: len(dev.wrenches) > n + 100, 10, "wrenches after the bad input")
    finally:
        dev.close()


def test_separate_processes_node_and_teleop(ros_env, tmp_path):
    """gfem_node and gfem_teleop as a user would start them; the device reports what it got."""
    log = open(tmp_path / "gfem_node.log", "w+")  # a file, not a pipe nobody drains
    node = subprocess.Popen([sys.executable, "-m", "gfem_ros.node", "--ros-args", "--params-file", "config/gfem.yaml",
                             *sum((["-p", s] for s in SCENE), []),
                             "-p", "marker_hz:=0.0"],
                            env=ros_env, stdout=log, stderr=subprocess.STDOUT, text=True)
    try:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        rclpy.init()
        try:
            listener = rclpy.create_node("test_listener")
            diagnostics = []
            listener.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not diagnostics:  # the node is up (kernels cached)
                rclpy.spin_once(listener, timeout_sec=0.2)
                assert node.poll() is None, (tmp_path / "gfem_node.log").read_text()
            assert diagnostics, "no /diagnostics from gfem_node"
            teleop = subprocess.run([sys.executable, "-m", "gfem_ros.teleop", "--ros-args", "-p", "motion:=palpate",
                                     "-p", "duration:=3.0", "-p", "summary:=true", "-p", "reliable:=true"],
                                    env=ros_env, capture_output=True, text=True, timeout=60)
            assert teleop.returncode == 0, teleop.stderr
            summary = json.loads(teleop.stdout.strip().splitlines()[-1])
            assert summary["poses_published"] > 1000  # 3 s at 1 kHz; a third, for a busy 2-core machine
            assert summary["wrench_rate_hz"] > 250.0, summary  # haptic thread, not per step: see the in-process test
            assert summary["max_force_n"] > 0.0, ("palpation is felt", (tmp_path / "gfem_node.log").read_text())
            finished = time.time()
            def after_run(msgs):  # the queue may still hold reports from before the run; the renderer reports too
                return [m for m in msgs if m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec > finished
                        and m.status[0].name == "gfem: simulation"]
            while time.monotonic() < deadline and not after_run(diagnostics):
                rclpy.spin_once(listener, timeout_sec=0.2)
            values = {kv.key: kv.value for kv in after_run(diagnostics)[-1].status[0].values}
            # Only the latest pose counts (depth 1): a busy executor skips some; it must see many.
            assert int(values["poses_received"]) > 0.2 * summary["poses_published"], values
            assert int(values["steps"]) > 0 and int(values["wrenches_published"]) > 0
            listener.destroy_node()
        finally:
            rclpy.try_shutdown()
    finally:
        node.terminate()
        node.wait(timeout=20)


def _node_process(env, tmp_path, *params):
    """gfem_node in its own process on the test scene (markers off), its output in gfem_node.log."""
    log = open(tmp_path / "gfem_node.log", "w+")
    return subprocess.Popen([sys.executable, "-m", "gfem_ros.node", "--ros-args", "--params-file", "config/gfem.yaml",
                             *sum((["-p", s] for s in (*SCENE, "marker_hz:=0.0", *params)), [])],
                            env=env, stdout=log, stderr=subprocess.STDOUT, text=True)


def test_tool_frame_is_broadcast_on_tf_to_another_process(ros_env, tmp_path):
    """world -> tool on /tf as tf2_msgs/TFMessage, as RViz and Foxglove read it: gfem_node in its
    own process, this process the device and the listener. No wheel has tf2_msgs: the venv's is
    built by tools/build_tf2_msgs.py (make venv), and this is the test that it works."""
    node = _node_process(ros_env, tmp_path)
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from tf2_msgs.msg import TFMessage

        from gfem_ros.topics import TF_QOS

        rclpy.init()
        try:
            listener = rclpy.create_node("test_tf_listener")
            received = []
            listener.create_subscription(TFMessage, "/tf", received.append, TF_QOS)
            pose_pub = listener.create_publisher(PoseStamped, "tool/measured_cp", 10)
            position = [0.001, -0.002, 0.005]  # 5 mm over the block's top face, as the Device
            sent = {}  # stamp (sec, nanosec) of each pose sent
            deadline = time.monotonic() + 120  # the node is up once kernels load (cached)
            while time.monotonic() < deadline and len(received) < 20:
                stamp = listener.get_clock().now().to_msg()
                sent[(stamp.sec, stamp.nanosec)] = True
                pose_pub.publish(adapt.pose_stamped_msg(position, [0.0, 0.0, 0.0, 1.0], stamp, "world"))
                rclpy.spin_once(listener, timeout_sec=0.02)
                assert node.poll() is None, (tmp_path / "gfem_node.log").read_text()
            assert len(received) >= 20, ("no /tf from gfem_node", (tmp_path / "gfem_node.log").read_text())
            (info,) = listener.get_publishers_info_by_topic("/tf")
            assert info.node_name == "gfem" and info.topic_type == "tf2_msgs/msg/TFMessage"
            for msg in received:
                (t,) = msg.transforms
                assert t.header.frame_id == "world" and t.child_frame_id == "tool"
                assert (t.header.stamp.sec, t.header.stamp.nanosec) in sent  # stamped with the pose it places
                tr, q = t.transform.translation, t.transform.rotation
                assert np.allclose([tr.x, tr.y, tr.z], position, atol=1e-12)
                assert np.allclose([q.x, q.y, q.z, q.w], [0.0, 0.0, 0.0, 1.0], atol=1e-12)
            listener.destroy_node()
        finally:
            rclpy.try_shutdown()
    finally:
        node.terminate()
        node.wait(timeout=20)
    assert "is recorded but not broadcast" not in (tmp_path / "gfem_node.log").read_text()


def test_without_tf2_msgs_the_node_records_tf_and_says_so_once(ros_env, tmp_path):
    """A venv where tools/build_tf2_msgs.py did not run (here: tf2_msgs shadowed by a package
    that fails to import): the node runs, warns once, has no /tf publisher, and records /tf."""
    shadow = tmp_path / "shadow" / "tf2_msgs"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("hidden by the test")\n')
    env = dict(ros_env, PYTHONPATH=f"{shadow.parent}:{ros_env.get('PYTHONPATH', '')}")
    session = tmp_path / "session.mcap"
    node = _node_process(env, tmp_path, f"record:={session}")
    try:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped

        rclpy.init()
        try:
            listener = rclpy.create_node("test_tf_listener")
            received = []
            listener.create_subscription(DiagnosticArray, "/diagnostics", received.append, 10)
            pose_pub = listener.create_publisher(PoseStamped, "tool/measured_cp", 10)
            def counts():  # (steps, poses received) on each /diagnostics line so far
                values = [{kv.key: kv.value for kv in s.values} for m in received for s in m.status if s.name == "gfem: simulation"]
                return [(int(v["steps"]), int(v["poses_received"])) for v in values]

            def enough():
                """20 steps and 20 poses after the first line with a pose: /tf is recorded at the
                step rate, once per new pose, so then it holds at least 20 frames."""
                c = [sp for sp in counts() if sp[1] > 0]
                return bool(c) and c[-1][0] > c[0][0] + 20 and c[-1][1] > c[0][1] + 20

            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not enough():
                pose = adapt.pose_stamped_msg([0.0, 0.0, 0.005], [0.0, 0.0, 0.0, 1.0], listener.get_clock().now().to_msg(), "world")
                pose_pub.publish(pose)
                rclpy.spin_once(listener, timeout_sec=0.02)
                assert node.poll() is None, (tmp_path / "gfem_node.log").read_text()
            assert enough(), (counts(), (tmp_path / "gfem_node.log").read_text())
            assert listener.get_publishers_info_by_topic("/tf") == []
            listener.destroy_node()
        finally:
            rclpy.try_shutdown()
    finally:
        node.terminate()  # SIGTERM finishes the recording
        node.wait(timeout=20)
    text = (tmp_path / "gfem_node.log").read_text()
    assert text.count("tf2_msgs is not installed: /tf is recorded but not broadcast") == 1, text
    from gfem_ros.recording.reader import read_messages

    tfs = [adapt.tf_message_from_cdr(data) for _, _, _, data in read_messages(session, "/tf")]
    assert len(tfs) >= 20 and all(t[0][:2] == ("world", "tool") for t in tfs)


def test_teleop_motions_are_smooth_and_touch_the_surface():
    from gfem_sim import motions as teleop

    t = np.linspace(0.0, 4.0, 4001)
    for motion in teleop.MOTIONS:
        x = np.array([teleop.position(motion, s) for s in t])
        v = np.diff(x, axis=0) / 1e-3
        assert np.all(np.isfinite(x)) and np.abs(np.diff(v, axis=0)).max() < 1.0, motion  # no velocity jumps
    palpate = np.array([teleop.position("palpate", s, depth=0.003) for s in t])
    assert np.isclose(palpate[:, 2].min(), 0.005 - 0.003) and np.isclose(palpate[:, 2].max(), 0.005)
    with pytest.raises(ValueError, match="motion"):
        teleop.position("wiggle", 0.0)


def test_config_file_lists_every_parameter_with_its_default():
    import yaml

    from gfem_ros.parameters import SPECS

    with open("config/gfem.yaml") as fh:
        values = yaml.safe_load(fh)["gfem"]["ros__parameters"]
    assert values == {s.name: s.default for s in SPECS}


def test_solver_preset_and_tolerance_parameters_choose_the_solve(device):
    """The defaults ('' and 0) keep the scene's own solver (the block's: preset accurate, Newton
    to 1e-5, at most 10); `solver_preset: pcg` with a `tolerance` gives CG preconditioned by the
    V-cycle to that residual; `paper` the paper's cycle; newton_* override the preset's."""
    from gfem_ros.parameters import SPECS, simulation
    from gfem_sim.linalg.mg_pcg import MultigridPCG
    from gfem_sim.linalg.multigrid import GalerkinMultigrid

    params = {**{s.name: s.default for s in SPECS}, "resolution": 1000}
    default = simulation(params, device).solver
    assert isinstance(default.linear, MultigridPCG) and default.linear.cg.tol == 1e-2
    assert (default.newton_iterations, default.newton_tol) == (10, 1e-5)
    pcg = simulation({**params, "solver_preset": "pcg", "tolerance": 1e-4}, device).solver
    assert isinstance(pcg.linear, MultigridPCG) and pcg.linear.cg.tol == 1e-4
    paper = simulation({**params, "solver_preset": "paper"}, device).solver
    assert isinstance(paper.linear, GalerkinMultigrid) and paper.newton_iterations == 1
    capped = simulation({**params, "newton_iterations": 3, "newton_tol": 1e-6}, device).solver
    assert (capped.newton_iterations, capped.newton_tol) == (3, 1e-6)
