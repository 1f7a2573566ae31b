"""Two instruments in gfem_node over the real middleware: each its own pose, jaw and wrench
topics; the recorded session replays exactly; bad instrument parameters and jaw angles are
refused naming them."""

import time

import numpy as np
import pytest

import msg_adapters as adapt
from test_node import Spinner, start_node, wait_for

TWO = dict(instruments=["probe", "grasper"], grasper_shape="grasper", grasper_radius=0.002, grasper_friction=0.8,
           grasper_jaw_length=0.02, grasper_max_jaw_angle=1.0)
Q = [0.0, 0.0, 0.0, 1.0]


class TwoArms:
    """A test device of two arms: poses at 500 Hz each, a jaw for the grasper; records the
    wrenches that come back on each arm's topic."""

    def __init__(self, ros):
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.node = ros.create_node("test_two_arms")
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pose_pubs = {n: self.node.create_publisher(PoseStamped, f"{n}/measured_cp", qos) for n in ("probe", "grasper")}
        self.jaw_pub = self.node.create_publisher(JointState, "grasper/jaw/measured_js", qos)
        self.wrenches = {n: [] for n in ("probe", "grasper")}
        for n in self.wrenches:
            self.node.create_subscription(WrenchStamped, f"{n}/contact_wrench", self.wrenches[n].append, 10)
        self.positions = {"probe": np.array([0.0, 0.0, 0.003]), "grasper": np.array([0.005, 0.0, 0.003])}
        self.jaw = 0.6
        self.spinner = Spinner(self.node)

    def publish(self):
        stamp = self.node.get_clock().now().to_msg()
        for n, pub in self.pose_pubs.items():
            pub.publish(adapt.pose_stamped_msg(self.positions[n], Q, stamp, "world"))
        self.jaw_pub.publish(adapt.jaw_state_msg(self.jaw, stamp))

    def stream(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.publish()
            time.sleep(0.002)

    def close(self):
        self.spinner.shutdown()
        self.node.destroy_node()


def test_two_instruments_have_their_own_topics_and_the_session_replays_exactly(ros, tmp_path):
    """A probe pressing 2 mm in and a grasper whose lower jaw dips into the top face, its jaw
    closing: each instrument's wrench comes on its own topic, in its own frame, and they are
    different forces (the probe's pushes up). A jaw angle beyond the grasper's maximum is refused
    and counted. The recorded session (both poses, the jaw, both wrenches as step records)
    replays to exactly the recorded wrenches and surface, and `gfem view` draws both."""
    from gfem_ros.recording.session import replay

    path = tmp_path / "two.mcap"
    node, spinner = start_node(ros, record=str(path), mesh_publish_hz=10.0, marker_hz=0.0, **TWO)
    arms = TwoArms(ros)
    try:
        assert [i.name for i in node.instruments] == ["probe", "grasper"]
        assert len({i.process.pid for i in node.instruments}) == 2  # a renderer process each (haptic_renderer: process)
        assert [i.model_pub.topic_name for i in node.instruments] == ["/probe/local_model", "/grasper/local_model"]
        assert node.pose_sub.topic_name == "/probe/measured_cp" and node.instruments[1].jaw_sub.topic_name == "/grasper/jaw/measured_js"
        wait_for(lambda: all(p.get_subscription_count() for p in arms.pose_pubs.values()), 30, "discovery")

        def steps_pass(n):  # streaming all along, as a device does
            target, deadline = node.sim.steps + n, time.monotonic() + 60
            while node.sim.steps < target:
                assert time.monotonic() < deadline, f"timed out waiting for {n} steps"
                arms.stream(0.02)

        steps_pass(5)
        for k in range(10):  # the jaw closes, one step per angle
            arms.jaw = 0.6 - 0.015 * (k + 1)
            steps_pass(1)
        steps_pass(3)
        assert node.sim._jaws["grasper"] == pytest.approx(0.45)
        rejected = node.stats["jaws_rejected"]
        arms.jaw = 1.5  # beyond grasper_max_jaw_angle
        wait_for(lambda: (arms.publish() or True) and node.stats["jaws_rejected"] > rejected, 10, "the jaw refused")
        arms.jaw = 0.45
        steps_pass(2)
        assert node.sim._jaws["grasper"] == pytest.approx(0.45)
        assert all(len(w) > 50 for w in arms.wrenches.values())
        assert node.stats["jaws_received"] > 10
        last = {n: w[-1] for n, w in arms.wrenches.items()}
        assert last["probe"].header.frame_id == "probe" and last["grasper"].header.frame_id == "grasper"
        force = {n: adapt.wrench_from_msg(m)[0] for n, m in last.items()}
        assert force["probe"][2] > 0.0 and np.linalg.norm(force["grasper"]) > 0.0, force
        assert np.linalg.norm(force["probe"] - force["grasper"]) > 0.1 * np.linalg.norm(force["probe"]), force
        steps = node.sim.steps
    finally:
        arms.close()
        spinner.shutdown()
        node.destroy_node()
    result = replay(path, progress=False)
    assert result["steps"] == steps > 10, result
    assert result["wrench_max_n"] > 0.0 and result["surface_frames"] > 3, result
    assert result["wrench_max_deviation_n"] == 0.0 and result["surface_max_deviation_m"] == 0.0, result
    assert result["topology_reproduced"], result

    # gfem view draws both: each instrument's frame, tip and wrench arrow, the grasper's jaws.
    from gfem_app.view import to_rerun
    from test_viewer import read_rrd

    to_rerun(path, rrd_path=tmp_path / "two.rrd", progress=False)
    data = read_rrd(tmp_path / "two.rrd")
    for entity in ("/world/probe", "/world/probe/tip", "/world/probe/wrench", "/world/grasper", "/world/grasper/tip",
                   "/world/grasper/wrench", "/world/grasper/jaws", "/plots/probe/wrench/force_norm", "/plots/grasper/wrench/fz"):
        assert entity in data, (entity, sorted(data))
    assert "/world/tool" not in data


@pytest.mark.parametrize("params, message", [
    (dict(instruments=["left", "left"]), "each name once"),
    (dict(instruments=["left", "2nd"]), "instrument name '2nd'"),
    (dict(instruments=[""]), "instrument name ''"),
    (dict(instruments=["tool", "pose"]), "instrument name 'pose' would give it the node's own parameter pose_frame"),
])
def test_bad_instrument_parameters_are_refused_naming_them(ros, params, message):
    from rclpy.parameter import Parameter

    from gfem_ros.node import GfemNode
    from gfem_sim.errors import GfemError

    with pytest.raises(GfemError, match=message):
        GfemNode(parameter_overrides=[Parameter(k, value=v) for k, v in dict(resolution="1000", **params).items()])


def test_another_instruments_shape_is_checked(ros):
    from rclpy.parameter import Parameter

    from gfem_ros.node import GfemNode
    from gfem_sim.errors import GfemError

    with pytest.raises(GfemError, match="hook_shape is 'hook'; allowed: sphere, capsule, blade, grasper"):
        GfemNode(parameter_overrides=[Parameter("resolution", value="1000"), Parameter("instruments", value=["hook"]),
                                      Parameter("hook_shape", value="hook")])


def test_teleop_two_arm_motion_drives_a_grasper_and_a_blade(ros):
    """gfem_teleop's two_arm motion against a node with a grasper and a blade: both arms' poses
    and the grasper's jaw are accepted, each arm gets wrenches back on its own topic, and the
    blade's cut line arrives once it has gone along it."""
    from rclpy.parameter import Parameter

    from gfem_ros.teleop import TeleopNode

    node, spinner = start_node(ros, instruments=["grasper", "blade"], grasper_shape="grasper", grasper_radius=0.002,
                               grasper_friction=0.8, blade_shape="blade", blade_radius=0.0005, marker_hz=0.0)
    # The motion lasts 1.2 s: it starts once each arm's pose reader (its renderer process) matched.
    teleop = TeleopNode(parameter_overrides=[Parameter("motion", value="two_arm"), Parameter("period", value=0.5),
                                             Parameter("duration", value=1.2), Parameter("rate_hz", value=500.0)])
    teleop_spin = Spinner(teleop)
    try:
        teleop.start()
        wait_for(teleop.done.is_set, 60, "the motion")
        wait_for(lambda: node.stats["cuts_received"] == 1, 20, "the cut line")
        d = node.diagnostics()
        # Best effort, depth 1: a busy executor takes the latest of each arm's messages, not all
        # 600 (a shared 2-core machine: ~100 measured); none may be refused.
        assert d["poses_rejected"] == 0 and d["jaws_rejected"] == 0 and d["jaws_received"] > 10, d
        assert d["poses_received"] > 20, d
        assert teleop.cut_sent and teleop.published > 100
        assert len(teleop.wrench_arrivals) > 20
        assert node.sim._jaws["grasper"] == pytest.approx(0.2)  # closed by the end
    finally:
        teleop.stop()
        teleop_spin.shutdown()
        teleop.destroy_node()
        spinner.shutdown()
        node.destroy_node()


def test_two_arm_motion_is_smooth_and_closes_then_retracts():
    from gfem_sim import motions

    t = np.linspace(0.0, 5.0, 5001)
    arms = [motions.two_arm(s) for s in t]
    g = np.array([a["grasper"][0] for a in arms])
    b = np.array([a["blade"][0] for a in arms])
    jaw = np.array([a["grasper"][2] for a in arms])
    for x in (g, b, jaw[:, None]):
        v = np.diff(x, axis=0) / 1e-3
        assert np.all(np.isfinite(x)) and np.abs(np.diff(v, axis=0)).max() < 1.0  # no velocity jumps
    assert jaw[0] == 0.8 and jaw[-1] == pytest.approx(0.2) and np.all(np.diff(jaw) <= 0.0)
    tips = g[:, 2] - 0.02 * np.cos(0.5 * jaw)  # the jaw tips' height: 2 mm in when the jaws start closing
    assert tips[0] == pytest.approx(0.005) and tips[500] == pytest.approx(-0.002)
    assert g[-1, 2] - g[500, 2] == pytest.approx(0.005, abs=1e-3) and g[-1, 0] == pytest.approx(-0.01)
    assert b[:, 2].min() == pytest.approx(-0.002) and b[-1, 2] > 0.0


def test_a_two_instrument_grasp_session_replays_exactly(tmp_path):
    """The flap grasp of test_instruments (jaws closed on the edge, a 5 mm lift, the jaws
    opened) with a probe pressing the flap's face, as the node records it (its parameters, the
    step records of both instruments and the jaw, the surface), without the middleware: the
    replay rebuilds the same two instruments from the recorded parameters and reproduces every
    wrench and surface frame bit for bit."""
    import gfem_sim
    from gfem_ros import parameters
    from gfem_ros.recording.session import replay, SessionRecorder
    from gfem_ros.topics import MESH_QOS
    from rclpy.qos import QoSProfile
    from test_instruments import CLOSED, HINGE, L, LIFT, OPEN, R, SIDEWAYS

    params = {spec.name: spec.default for spec in parameters.SPECS}
    params.update(scene="flap", resolution="3000", rate_hz=50.0, instruments=["grasper", "probe"])
    for name in ("grasper", "probe"):
        params.update({spec.name: spec.default for spec in parameters.instrument_specs(name)})
    params.update(grasper_shape="grasper", grasper_radius=R, grasper_friction=0.8, grasper_jaw_length=L, grasper_max_jaw_angle=0.6,
                  probe_radius=0.003)
    sim = parameters.simulation(params, gfem_sim.init("cpu"))
    path = tmp_path / "grasp.mcap"
    recorder = SessionRecorder(path, params)
    recorder.add_topic("/surface_mesh", "shape_msgs/msg/Mesh", MESH_QOS)
    recorder.add_topic("/surface_points", "sensor_msgs/msg/PointCloud2", QoSProfile(depth=2))
    probe = np.array([0.0, 0.0015 + 0.003 - 0.0005, -0.02])  # 0.5 mm into the flap's face
    schedule = [(HINGE, OPEN + (CLOSED - OPEN) * (k + 1) / 6) for k in range(6)]
    schedule += [(HINGE + np.array([0.0, 0.0, LIFT * min(1.0, (k + 1) / 8)]), CLOSED) for k in range(10)]
    schedule += [(HINGE + np.array([0.0, 0.0, LIFT]), OPEN) for k in range(4)]
    forces = []
    for k, (hinge, jaw) in enumerate(schedule):
        sim.set_tool_pose(hinge, SIDEWAYS, "grasper")
        sim.set_jaw(jaw, "grasper")
        sim.set_tool_pose(probe, Q, "probe")
        report = sim.step()
        forces.append(report.instruments["grasper"].force)
        recorder.write_step(sim, report)
        vertices, triangles = sim.surface()
        if report.topology_changed or k == 0:
            recorder.write("/surface_mesh", adapt.mesh_cdr(vertices, triangles))
        recorder.write("/surface_points", adapt.pointcloud2_cdr(vertices, report.time, "world"))
    recorder.close()
    assert min(f[2] for f in forces[6:16]) < -0.005  # the grasp pulled on the grasper (the flap's tension)
    assert np.linalg.norm(report.instruments["probe"].force) > 0.0

    result = replay(path, progress=False)
    assert result["steps"] == len(schedule), result
    assert result["wrench_max_deviation_n"] == 0.0 and result["surface_max_deviation_m"] == 0.0, result
    assert result["surface_frames"] == len(schedule) and result["topology_reproduced"], result
