"""Bad input and faults: each is refused or survived with a reason, and the node keeps running.

Unit tests for the pose gate and the divergence guard; the same classes through the node over
the real middleware; a full disk under a recording node; a missing GPU.
"""

import errno
import os
import time

import numpy as np
import pytest
from test_node import Device, start_node, wait_for

from gfem_ros.input_checks import check_cut_line, PoseGate
import msg_adapters as adapt

BOUNDS = (np.array([-0.05, -0.05, -0.1]), np.array([0.05, 0.05, 0.0]))
Q = [0.0, 0.0, 0.0, 1.0]


def test_pose_gate_refuses_each_bad_class_with_its_reason():
    gate = PoseGate("world", BOUNDS, margin=0.1, max_jump=0.02, max_lead=0.5, max_age=2.0)
    now = 1000.0
    assert gate.check([0, 0, 0.01], Q, now, "world", now) == (True, "")
    cases = [
        ([np.nan, 0, 0], Q, now, "world", "not finite"),
        ([0, 0, 0.01], [0, 0, 0, 0], now, "world", "quaternion is zero"),
        ([0, 0, 0.01], [0, 0, 0, 2.0], now, "world", "norm"),
        ([0, 0, 0.01], Q, now, "camera", "frame_id"),
        ([0, 0, 0.01], Q, now + 5.0, "world", "future"),
        ([0, 0, 0.01], Q, now - 1.0, "world", "out of order"),
        ([0, 0, 0.01], Q, now - 3.0, "world", "max_stamp_age"),
        ([1.0, 0, 0.0], Q, now, "world", "outside the scene"),
        ([0.04, 0, 0.01], Q, now, "world", "jumped"),
    ]
    for position, q, stamp, frame, reason in cases:
        ok, why = gate.check(position, q, stamp, frame, now)
        assert not ok and reason in why, (position, q, stamp, frame, why)
        assert (gate.refused == "too_old") == (reason == "max_stamp_age"), (reason, gate.refused)
    assert gate.check([0.001, 0, 0.01], Q, now + 0.001, "", now)[0], "an unset frame_id and small steps pass"
    assert gate.check([0.002, 0, 0.01], Q, 0.0, "world", now)[0], "an unstamped pose passes"
    assert gate.refused == ""
    # Off (0): any age passes that is in order.
    assert PoseGate("world", BOUNDS).check([0, 0, 0.01], Q, now - 3600.0, "world", now)[0]


def test_a_pose_gate_with_new_limits_keeps_the_stream_order():
    """A node rebuilds its gate on a parameter change: the order and the jump origin go on."""
    gate = PoseGate("world", BOUNDS, max_jump=0.02)
    assert gate.check([0, 0, 0.01], Q, 1000.0, "world", 1000.0)[0]
    again = PoseGate("world", BOUNDS, max_jump=0.01).carry_over(gate)
    ok, why = again.check([0, 0, 0.01], Q, 999.0, "world", 1000.0)
    assert not ok and "out of order" in why
    assert not again.check([0.015, 0, 0.01], Q, 1000.0, "world", 1000.0)[0], "a jump from the carried-over pose"


def test_pose_gate_takes_a_device_that_stays_away_as_a_real_move():
    gate = PoseGate("world", BOUNDS, max_jump=0.02, settle=20)
    assert gate.check([0, 0, 0.01], Q, 0.0, "world", 0.0)[0]
    results = [gate.check([0.04, 0.0, 0.01 + 1e-5 * k], Q, 0.0, "world", 0.0)[0] for k in range(25)]
    assert results[:19] == [False] * 19 and all(results[19:]) and gate.resettled == 1
    # A single glitch among good poses never gets through.
    assert not gate.check([0.0, 0.0, 0.01], Q, 0.0, "world", 0.0)[0]


def test_cut_line_checks():
    assert check_cut_line(np.zeros((1, 3)), "world", "world", BOUNDS, 0.02).startswith("a cut line needs")
    assert "non-finite" in check_cut_line(np.array([[0, 0, 0], [np.nan, 0, 0]]), "world", "world", BOUNDS, 0.02)
    assert "misses the body" in check_cut_line(np.array([[1.0, 0, 0], [1.1, 0, 0]]), "world", "world", BOUNDS, 0.02)
    assert "frame_id" in check_cut_line(np.zeros((2, 3)), "map", "world", BOUNDS, 0.02)
    assert check_cut_line(np.array([[-0.03, 0, 0.001], [0.03, 0, 0.001]]), "", "world", BOUNDS, 0.02) is None


DIVERGING = {"preset": "paper", "smoother": "damped_jacobi", "pre_sweeps": 1, "coarse_iterations": 2, "newton_iterations": 1}


def _press(sim, steps=60):
    forces = []
    for k in range(steps):
        sim.set_tool_pose([0.0, 0.0, 0.005 - min(0.02 * k, 0.004)], Q)  # 1 m/s in, then held 4 mm deep
        forces.append(sim.step().force)
    return np.array(forces)


def test_divergence_check_catches_nan_inf_and_speed(device):
    """The check reduces on the device: one non-finite component anywhere, or one node faster
    than max_speed, fails the step; slow finite motion passes without the energy test."""
    import gfem_sim
    from gfem_sim.simulation import Simulation
    from gfem_sim.state import State

    sim = Simulation(gfem_sim.load_scene("block", resolution=1000), device, dt=0.02, max_speed=50.0, energy_check_speed=0.1)
    before = State(sim.model)
    n = sim.model.node_count
    cases = {"rest": (None, None, True), "slow": ("v", 0.05, True), "too fast": ("v", 60.0, False),
             "nan x": ("x", np.nan, False), "inf v": ("v", np.inf, False), "-inf x": ("x", -np.inf, False)}
    for name, (field, value, sane) in cases.items():
        after = State(sim.model)
        if field is not None:
            values = (after.positions if field == "x" else after.velocities).numpy().copy()
            values[n // 2, 1] = value if field == "x" else values[n // 2, 1] + value
            (after.positions if field == "x" else after.velocities).assign(values)
        assert sim._sane(sim.solver, before, after) is sane, name


def test_a_diverging_solver_is_rolled_back_and_retaken(device, tmp_path):
    """Damped Jacobi (theta 1.53 > 4/3 on Kuhn-split tets) with one sweep and two coarse
    iterations really diverges under a pressing tool: speeds grow ~2x a step from step 11 and
    reach 300 m/s by step 23 without the guard (measured). On the block's five-tet split the same
    configuration stays stable (0.2 m/s, measured), so this is the block as it was meshed before
    (Kuhn split, graded 16x)."""
    from importlib import resources

    import gfem_sim
    from gfem_sim.simulation import Simulation

    kuhn = tmp_path / "block_kuhn.yaml"
    kuhn.write_text(resources.files("gfem_sim.scenes").joinpath("block.yaml").read_text()
                    .replace("split: five", "split: kuhn").replace("ratio: 8.0", "ratio: 16.0"))
    scene = gfem_sim.load_scene(kuhn, resolution=1000)
    assert scene.mesh_spec["split"] == "kuhn"
    unguarded = Simulation(scene, device, solver_overrides=DIVERGING, dt=0.02, max_speed=np.inf, energy_check_speed=np.inf)
    _press(unguarded, 24)
    assert np.abs(unguarded.state.velocities.numpy()).max() > 50.0, "the configuration must really diverge"

    sim = Simulation(scene, device, solver_overrides=DIVERGING, dt=0.02)
    forces = _press(sim)
    assert sim.rollbacks > 0 and sim.unrecovered == 0
    assert np.all(np.isfinite(forces)) and np.abs(sim.state.velocities.numpy()).max() < 1.0
    # The guarded run's force stays within what the safe solver gives for this press.
    safe = Simulation(scene, device, dt=0.02)
    reference = _press(safe)
    assert safe.rollbacks == 0, "no false alarm on the stable solver"
    assert np.linalg.norm(forces[-1]) < 3.0 * np.linalg.norm(reference[-1]) + 0.1


def test_node_refuses_bad_poses_and_cut_lines_over_the_middleware(ros):
    from rclpy.parameter import Parameter

    node, spinner = start_node(ros)
    dev = Device(ros, depth=-0.002, stream=False)
    try:
        wait_for(lambda: dev.pose_pub.get_subscription_count() > 0 and node.wrench_pub.get_subscription_count() > 0, 30, "discovery")
        clock = dev.node.get_clock()

        def pose(p, stamp=None, frame="world", q=Q):
            return adapt.pose_stamped_msg(p, q, clock.now().to_msg() if stamp is None else stamp, frame)

        def send(msg):
            dev.pose_pub.publish(msg)
            time.sleep(0.15)  # depth 1: one at a time

        # A good one first: the jump and order checks need a last pose. Both pose gates must have
        # it, the node's and its renderer process's (the step also takes the renderer's latest
        # accepted pose): a best-effort reader may drop a message sent just after discovery,
        # and a gate without a last pose would take the jump below. Sent, freshly stamped (an old
        # stamp is refused), until both have it.
        renderer = node.haptic_process
        first = None

        def both_have_it():
            nonlocal first
            first = clock.now().to_msg()
            send(pose([0.0, 0.0, 0.007], stamp=first))
            return node.stats["poses_received"] > 0 and (renderer is None or renderer.latest_pose() is not None)

        wait_for(both_have_it, 10, "the first pose, at the node and at its renderer")
        received = node.stats["poses_received"]
        soon = adapt.pose_stamped_msg([0, 0, 0], Q, first.sec + 1e-9 * first.nanosec + 1e-3).header.stamp  # 1 ms later
        future = clock.now().to_msg()
        future.sec += 10
        bad = [pose([0.0, 0.0, 0.007], frame="camera"), pose([0.0, 0.0, 0.007], stamp=future),
               pose([0.0, 0.0, 0.007], stamp=adapt.pose_stamped_msg([0, 0, 0], Q, 1.0).header.stamp),  # older
               pose([2.0, 0.0, 0.0]), pose([0.04, 0.0, 0.007], stamp=soon), pose([0.0, 0.0, 0.007], q=[0.0, 0.0, 0.0, 0.0])]
        for msg in bad:
            send(msg)
        wait_for(lambda: node.stats["poses_rejected"] == len(bad), 10, f"{len(bad)} rejections, got {node.stats}")
        assert node.stats["poses_received"] == received
        assert np.allclose(node.sim.tool.position, [0.0, 0.0, 0.007]) or node.sim.steps == 0
        nan_line = adapt.polygon_stamped_msg(np.zeros((2, 3)), 0.0, "world")
        nan_line.polygon.points[1].x = float("nan")  # the adapter refuses to build it; a device may not
        dev.cut_pub.publish(nan_line)
        dev.cut_pub.publish(adapt.polygon_stamped_msg(np.array([[1.0, 1.0, 1.0], [1.1, 1.0, 1.0]]), 0.0, "world"))
        wait_for(lambda: node.stats["cuts_rejected"] == 2, 10, "two cut rejections")
        # Near the body but crossing nothing (above the top face, swept upward): counted as missed.
        assert node.set_parameters([Parameter("cut_direction", value=[0.0, 0.0, 1.0])])[0].successful
        dev.cut_pub.publish(adapt.polygon_stamped_msg(np.array([[-0.02, 0.0, 0.01], [0.02, 0.0, 0.01]]), 0.0, "world"))
        wait_for(lambda: node.stats["cuts_missed"] == 1, 10, "a missed cut")
        assert node.sim.state.damaged_edge_count == 0
        n = len(dev.wrenches)
        wait_for(lambda: len(dev.wrenches) > n + 100, 10, "wrenches keep coming")
    finally:
        dev.close()
        spinner.shutdown()
        node.destroy_node()


def test_node_never_renders_a_diverged_step(ros, tmp_path):
    """The diverging solver from a scene file: rollbacks are reported, every wrench is finite
    and within max_force, and the tool is felt."""
    import yaml
    from importlib import resources

    scene = yaml.safe_load((resources.files("gfem_sim.scenes") / "block.yaml").read_text())
    scene["solver"].update({k: v for k, v in DIVERGING.items() if k != "newton_iterations"})
    path = tmp_path / "diverging_block.yaml"
    path.write_text(yaml.safe_dump(scene))
    node, spinner = start_node(ros, scene=str(path), newton_iterations=1, contact_smoothing=0.05)
    dev = Device(ros, depth=0.004)
    try:
        wait_for(lambda: node.stats["rollbacks"] > 0, 60, "a rollback")
        time.sleep(1.0)
        wait_for(lambda: len(dev.wrenches) > 100, 30, "the device's wrenches")  # the renderer may discover it after the rollback
        forces = np.array([adapt.wrench_from_msg(m)[0] for _, m in dev.wrenches])
        assert np.all(np.isfinite(forces)) and np.linalg.norm(forces, axis=1).max() <= node.params["max_force"] + 1e-9
        assert node.diagnostics()["unrecovered_steps"] == 0
    finally:
        dev.close()
        spinner.shutdown()
        node.destroy_node()


class FillingDisk:
    """A file that takes `budget` bytes, then fails as a full disk does (ENOSPC on write)."""

    def __init__(self, path, budget):
        self.f, self.left = open(path, "wb"), budget

    def write(self, data):
        if len(data) > self.left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.left -= len(data)
        return self.f.write(data)

    def __getattr__(self, name):
        return getattr(self.f, name)


@pytest.mark.parametrize("budget", [0, 200_000], ids=["full-at-start", "fills-up"])
def test_a_full_disk_stops_the_recording_not_the_node(ros, tmp_path, monkeypatch, budget):
    import gfem_ros.recording as recording
    from gfem_ros.recording import writer

    if budget == 0:  # the kernel's own full device
        monkeypatch.setattr(writer, "_open_output", lambda path: open("/dev/full", "wb"))
    else:
        monkeypatch.setattr(writer, "_open_output", lambda path: FillingDisk(path, budget))
    node, spinner = start_node(ros, record=str(tmp_path / "session.mcap"))
    dev = Device(ros, depth=0.001)
    try:
        wait_for(lambda: node.diagnostics().get("recording_error"), 30, "the recording error")
        assert "disk full" in node.diagnostics()["recording_error"]
        n, steps = len(dev.wrenches), node.sim.steps
        wait_for(lambda: len(dev.wrenches) > n + 100 and node.sim.steps > steps + 5, 10, "the node goes on")
    finally:
        dev.close()
        spinner.shutdown()
        node.destroy_node()
    if budget:
        assert recording.summary(tmp_path / "session.mcap")["message_count"] > 0, "what fitted is readable"


def test_an_existing_recording_is_never_overwritten(ros, tmp_path):
    from gfem_sim.errors import GfemError

    path = tmp_path / "session.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(GfemError, match="does not overwrite"):
        start_node(ros, record=str(path))
    assert path.read_bytes() == b"precious"


def test_splitting_needs_a_bag_folder(ros, tmp_path):
    from gfem_sim.errors import GfemError

    with pytest.raises(GfemError, match="record_split_s.*record_layout:=rosbag2"):
        start_node(ros, record=str(tmp_path / "session.mcap"), record_split_s=1.0)
    assert not (tmp_path / "session.mcap").exists()


def test_missing_gpu_falls_back_to_cpu_with_a_warning(caplog):
    import warp as wp

    import gfem_sim

    if wp.is_cuda_available():
        pytest.skip("this machine has a CUDA device: the fallback cannot be observed")
    with caplog.at_level("WARNING", logger="gfem"):
        device = gfem_sim.init("cuda")
    assert device.is_cpu and any(r.levelname == "WARNING" and "using cpu" in r.getMessage() for r in caplog.records)
