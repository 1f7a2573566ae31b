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
    replays to exactly the recorded wrenches and surface."""
    from gfem_ros.recording.session import replay

    path = tmp_path / "two.mcap"
    node, spinner = start_node(ros, record=str(path), mesh_publish_hz=10.0, marker_hz=0.0, **TWO)
    arms = TwoArms(ros)
    try:
        assert [i.name for i in node.instruments] == ["probe", "grasper"]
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


@pytest.mark.parametrize("params, message", [
    (dict(instruments=["left", "left"]), "each name once"),
    (dict(instruments=["left", "2nd"]), "instrument name '2nd'"),
    (dict(instruments=[""]), "instrument name ''"),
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
