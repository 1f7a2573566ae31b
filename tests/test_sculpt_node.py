"""gfem_node's sculpting tools over the real middleware: the `anchor` topic, the brush
(`tool_mode` parameter) and the `~/save` service, on the clay `ball` scene."""

import json
from pathlib import Path
import time

import numpy as np
from test_node import Spinner, start_node, wait_for

import msg_adapters as adapt

BALL = {"scene": "ball", "resolution": "2000", "rate_hz": 50.0, "marker_hz": 0.0, "mesh_publish_hz": 5.0}


def _client_node(ros):
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker

    from gfem_ros.topics import ANCHOR_QOS

    node = ros.create_node("test_sculptor")
    node.anchor_pub = node.create_publisher(Marker, "anchor", ANCHOR_QOS)
    node.pose_pub = node.create_publisher(PoseStamped, "tool/measured_cp", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    node.wrenches = []
    node.create_subscription(WrenchStamped, "tool/contact_wrench", node.wrenches.append, 10)
    return node


def _sphere(anchor_id, center, radius, action=0, kind=2, frame="world"):
    from visualization_msgs.msg import Marker

    m = Marker(id=anchor_id, action=action, type=kind)
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in center)
    m.scale.x = m.scale.y = m.scale.z = 2.0 * radius
    return m


def test_anchor_topic_pins_moves_and_releases(ros):
    from visualization_msgs.msg import Marker

    gfem, spinner = start_node(ros, **BALL)
    client = _client_node(ros)
    client_spin = Spinner(client)
    try:
        wait_for(lambda: client.count_subscribers("anchor") > 0, 20, "the node's anchor subscription")
        side = np.array([0.03, 0.0, 0.0])  # the ball's equator
        client.anchor_pub.publish(_sphere(4, side, 0.008))
        wait_for(lambda: 4 in gfem.sim.attachments.anchors, 20, "anchor 4 pinned")
        nodes = gfem.sim.attachments.anchors[4].nodes
        rest = gfem.sim.model.mesh.vertices[nodes]
        client.anchor_pub.publish(_sphere(4, side + [0.002, 0.0, 0.0], 0.008))  # same id and size: retract 2 mm
        wait_for(lambda: np.allclose(gfem.sim.attachments.anchors[4].center, side + [0.002, 0.0, 0.0]), 20, "anchor 4 moved")
        # The jump is applied in one step (a real device would stream small moves); give it time.
        wait_for(lambda: abs((gfem.sim.positions()[nodes] - rest)[:, 0].mean() - 0.002) < 1e-4, 30,
                 "the anchored nodes following the anchor")
        client.anchor_pub.publish(_sphere(0, [1.0, 1.0, 1.0], 0.01, kind=Marker.CUBE))  # not a sphere: refused
        wait_for(lambda: gfem.stats["anchors_rejected"] >= 1, 20, "the cube refused")
        client.anchor_pub.publish(_sphere(5, [1.0, 1.0, 1.0], 0.01))  # a sphere holding no node: reported
        wait_for(lambda: gfem.stats["anchors_rejected"] >= 2, 20, "the empty anchor reported")
        client.anchor_pub.publish(_sphere(4, side, 0.008, action=Marker.DELETE))
        wait_for(lambda: not gfem.sim.attachments.anchors, 20, "anchor 4 released")
        assert gfem.stats["anchors_received"] == 4  # the empty one too: the topic took it, the step reported it
        assert gfem.diagnostics()["anchors"] == 0
    finally:
        client_spin.shutdown()
        client.destroy_node()
        spinner.shutdown()
        gfem.destroy_node()


def test_brush_mode_drags_the_surface_and_the_wrench_pulls_back(ros):
    from rclpy.parameter import Parameter

    gfem, spinner = start_node(ros, **BALL)
    client = _client_node(ros)
    client_spin = Spinner(client)
    try:
        assert gfem.set_parameters([Parameter("tool_mode", value="brush")])[0].successful
        assert not gfem.set_parameters([Parameter("tool_mode", value="smudge")])[0].successful
        top = gfem.sim.model.mesh.vertices[:, 2].max()
        start = np.array([0.0, 0.0, top + gfem.sim.tool.radius - 0.004])  # pressed 4 mm in: the tool touches

        def stream(position, seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                client.pose_pub.publish(adapt.pose_stamped_msg(position, [0.0, 0.0, 0.0, 1.0], client.get_clock().now().to_msg(), "world"))
                time.sleep(0.005)

        def grabbed():  # streamed until then: the pose's reader (the renderer process) matches in a second or so
            stream(start, 0.1)
            return gfem.sim.attachments.grab is not None

        wait_for(grabbed, 20, "the brush grabbing the surface")
        for k in range(1, 21):  # pull up 4 mm in 0.2 mm moves (each within the pose jump limit)
            stream(start + [0.0, 0.0, 0.0002 * k], 0.05)
        stream(start + [0.0, 0.0, 0.004], 1.0)
        rise = gfem.sim.positions()[:, 2].max() - top
        assert rise > 0.5 * 0.004, rise  # the surface came up with the tool (0.9 x in the core test)
        # The clay pulls the tool back down (tool frame = world here). Held and waited for: where a
        # step takes longer than the haptic model's stale_time (0.5 s; a loaded CI CPU at the
        # accurate default), the rendered force fades to zero between steps and ramps back at each.
        held = start + [0.0, 0.0, 0.004]

        def pulls_back():
            stream(held, 0.05)
            return adapt.wrench_from_msg(client.wrenches[-1])[0][2] < 0.0

        wait_for(pulls_back, 20, "a wrench pulling the tool back down")
        assert gfem.diagnostics()["grabbed_nodes"] > 0
        assert gfem.set_parameters([Parameter("tool_mode", value="contact")])[0].successful
        wait_for(lambda: gfem.sim.attachments.grab is None, 20, "the grab released")
    finally:
        client_spin.shutdown()
        client.destroy_node()
        spinner.shutdown()
        gfem.destroy_node()


def test_save_service_writes_meshes_that_load_back(ros, tmp_path):
    import meshio
    import trimesh
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    gfem, spinner = start_node(ros, **BALL)
    client = _client_node(ros)
    client_spin = Spinner(client)
    try:
        assert gfem.set_parameters([Parameter("export_dir", value=str(tmp_path / "out"))])[0].successful
        assert not gfem.set_parameters([Parameter("export_dir", value=" ")])[0].successful
        save = client.create_client(Trigger, "gfem/save")
        assert save.wait_for_service(timeout_sec=10.0)
        future = save.call_async(Trigger.Request())
        wait_for(future.done, 30, "the save service")
        answer = future.result()
        assert answer.success, answer.message
        written = json.loads(answer.message)
        assert written["watertight"] and Path(written["tet_mesh"]).parent == tmp_path / "out"
        assert trimesh.load(written["surface"], process=True).is_watertight
        tets = meshio.read(written["tet_mesh"])
        assert tets.cells_dict["tetra"].shape[0] == gfem.sim.model.tet_count
        assert "plastic_strain" in tets.cell_data  # the ball is ductile
        assert gfem.stats["saves"] == 1
        # A folder that cannot be created: the service says so and the node keeps running.
        (tmp_path / "file").write_text("")
        assert gfem.set_parameters([Parameter("export_dir", value=str(tmp_path / "file" / "sub"))])[0].successful
        future = save.call_async(Trigger.Request())
        wait_for(future.done, 30, "the failing save")
        assert not future.result().success and "save failed" in future.result().message
        steps = gfem.sim.steps
        wait_for(lambda: gfem.sim.steps > steps + 5, 20, "steps after the failed save")
    finally:
        client_spin.shutdown()
        client.destroy_node()
        spinner.shutdown()
        gfem.destroy_node()


def test_a_session_with_anchors_and_the_brush_replays_exactly(ros, tmp_path):
    from rclpy.parameter import Parameter

    from gfem_ros.recording.reader import read_messages
    from gfem_ros.recording.session import STEP_COMMAND, replay

    path = tmp_path / "sculpt.mcap"
    gfem, spinner = start_node(ros, record=str(path), **BALL)
    client = _client_node(ros)
    client_spin = Spinner(client)
    try:
        wait_for(lambda: client.count_subscribers("anchor") > 0, 20, "the node's anchor subscription")
        client.anchor_pub.publish(_sphere(1, [0.03, 0.0, 0.0], 0.008))
        wait_for(lambda: 1 in gfem.sim.attachments.anchors, 20, "anchor 1")
        assert gfem.set_parameters([Parameter("tool_mode", value="brush")])[0].successful
        top = gfem.sim.model.mesh.vertices[:, 2].max()

        def received():  # the pose's reader (the renderer process) may match a second after the anchor's
            z = top + gfem.sim.tool.radius - 0.004
            client.pose_pub.publish(adapt.pose_stamped_msg([0.0, 0.0, z], [0.0, 0.0, 0.0, 1.0], client.get_clock().now().to_msg(), "world"))
            time.sleep(0.005)
            return gfem.stats["poses_received"] > 0

        wait_for(received, 20, "the first pose taken")
        first = gfem.sim.steps
        deadline = time.monotonic() + 120
        while gfem.sim.steps < first + 40 and time.monotonic() < deadline:  # press in, then pull up 3 mm
            k = gfem.sim.steps - first
            z = top + gfem.sim.tool.radius - 0.004 + 0.003 * min(1.0, max(0.0, (k - 10) / 20))
            client.pose_pub.publish(adapt.pose_stamped_msg([0.0, 0.0, z], [0.0, 0.0, 0.0, 1.0], client.get_clock().now().to_msg(), "world"))
            time.sleep(0.005)
        assert gfem.sim.attachments.grab is not None and gfem.sim.steps >= first + 40
    finally:
        client_spin.shutdown()
        client.destroy_node()
        spinner.shutdown()
        gfem.destroy_node()
    ops = [data for topic, _, _, data in read_messages(path) if topic == STEP_COMMAND]
    assert len(ops) >= 2  # the pin and the mode change (and the start-up mode)
    result = replay(path, progress=False)
    assert result["steps"] >= 40 and result["wrench_max_n"] > 0.0
    assert result["wrench_max_relative_deviation"] <= 1e-6, result  # the same physics, replayed exactly
    assert result["topology_reproduced"]
