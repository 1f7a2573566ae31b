"""The haptic renderer outside the simulation's interpreter (issue 18): its shared memory, the
child process the node starts, what happens when either side stops, and `gfem_haptics` over
localhost. Real processes, rclpy and Fast DDS; no timed assertions (rates are the bench's)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from test_node import Device, start_node, wait_for

from gfem_ros.haptics.shared import MODEL_SIZE, SharedChannel
import msg_adapters as adapt

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
X0 = np.array([0.0, 0.0, 0.004])  # the tool's position in these tests [m]


def _env(ros_env):
    return {**ros_env, "PYTHONPATH": os.pathsep.join(p for p in (ROOT, ros_env.get("PYTHONPATH", "")) if p)}


def _vector(force, k=0.0, resets=0, valid=True, position=X0):
    K = -k * np.eye(3)
    return adapt.local_model_vector(position, force, np.zeros(3), K, np.zeros((3, 3)), time.monotonic(), 0.0, valid, resets,
                                    ((-0.05, -0.05, -0.1), (0.05, 0.05, 0.0)))


def _settings(**over):
    from gfem_ros.haptics.renderer import renderer_settings
    from gfem_ros.parameters import SPECS

    params = {s.name: s.default for s in SPECS}
    params.update(over)
    return renderer_settings(params, ((-0.05, -0.05, -0.1), (0.05, 0.05, 0.0)))


class Listener:
    """Device poses at X0 at 1 kHz (test_node.Device), plus what the renderers say on /diagnostics."""

    def __init__(self, ros, depth):
        from diagnostic_msgs.msg import DiagnosticArray

        self.device = Device(ros, depth=depth)  # pose z = 0.005 - depth
        self.renderers = {}  # pid -> the latest "gfem: haptic renderer" status
        self._forces = []  # (arrival, force) of device.wrenches, decoded
        self.process_status = []
        self.device.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)

    def _on_diagnostics(self, msg):
        for s in msg.status:
            if s.name == "gfem: haptic renderer":
                self.renderers[int(s.hardware_id.split()[1])] = s
            elif s.name == "gfem: haptic process":
                self.process_status.append(s)

    def forces(self, since=0.0):
        """The forces received so far (decoded once each: tests poll this while 1 kHz wrenches come)."""
        got = self.device.wrenches[len(self._forces):]
        self._forces += [(t, adapt.wrench_from_msg(m)[0]) for t, m in got]
        return np.array([f for t, f in self._forces if t >= since]).reshape(-1, 3)

    def close(self):
        self.device.close()


def _level(status) -> int:
    """A DiagnosticStatus's level (rclpy gives the byte field as bytes)."""
    return ord(status.level) if isinstance(status.level, bytes) else int(status.level)


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_snapshot_is_never_torn():
    """A writer process rewrites the model block as fast as it can, every value the same number
    each time; the reader here must never see two numbers in one snapshot."""
    channel = SharedChannel.create()
    writer = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import numpy as np, time
        from gfem_ros.haptics.shared import SharedChannel, MODEL_SIZE
        c = SharedChannel.attach({channel.name!r})
        v = np.empty(MODEL_SIZE)
        k, end = 0, time.monotonic() + 2.0
        while time.monotonic() < end:
            k += 1
            v[:] = k
            c.model.write(v)
            c.write_status({{"ticks": k, "heartbeat": k, "wrenches": k}})
        c.close()
        """)], env={**os.environ, "PYTHONPATH": ROOT})
    try:
        seen, reads = set(), 0
        while writer.poll() is None:
            got = channel.model.read()
            if got is None:
                continue
            values, seq = got
            assert values.shape == (MODEL_SIZE,) and np.all(values == values[0]), f"torn snapshot at sequence {seq}: {values}"
            status = channel.read_status()
            if status is not None:
                assert status["ticks"] == status["heartbeat"] == status["wrenches"], status
            seen.add(values[0])
            reads += 1
        assert writer.returncode == 0
        assert reads > 100 and len(seen) > 100, "the reader must have raced many writes to test anything"
    finally:
        writer.kill()
        channel.close()


@pytest.mark.parametrize("name", ["wrenches", "poses"])
def test_the_message_logs_keep_order_and_count_what_they_dropped(name):
    channel = SharedChannel.create()
    try:
        log = getattr(channel, name)
        for i in range(10):
            assert log.append(f"wrench {i}".encode(), i)
        assert [d for d, _ in log.drain()] == [f"wrench {i}".encode() for i in range(10)]
        assert log.drain() == []
        for i in range(log.capacity + 5):  # the reader fell behind by 5 slots
            log.append(b"x%d" % i, i)
        got = log.drain()
        assert len(got) == log.capacity and log.dropped == 5 and got[0][0] == b"x5"
        assert not log.append(bytes(1000), 0), "a message longer than a slot is refused, not cut"
    finally:
        channel.close()


def test_the_node_renders_in_a_separate_process_and_restarts_it_after_a_crash(ros):
    """The default node renders in a child process: its pid differs from the node's, it is the
    wrench's publisher, and the model it renders is on tool/local_model. Killed, the node
    reports it on /diagnostics, fades the last wrench to zero and starts a new one."""
    from std_msgs.msg import Float64MultiArray

    node, spinner = start_node(ros)
    listener = Listener(ros, depth=0.002)
    models = []
    listener.device.node.create_subscription(Float64MultiArray, "tool/local_model", models.append, 10)
    try:
        assert node.params["haptic_renderer"] == "process"
        child = node.haptic_process.pid
        assert child != os.getpid()
        wait_for(lambda: len(listener.device.wrenches) > 300 and child in listener.renderers and models
                 and listener.forces()[-1][2] > 0.0, 60, "wrenches pushing back, the renderer's diagnostics and the local model")
        publishers = {i.node_name for i in listener.device.node.get_publishers_info_by_topic("/tool/contact_wrench")}
        assert "gfem_haptics" in publishers, publishers
        # The renderer alone reads the pose stream (the node's executor takes none of it); its gate
        # counts for the node.
        readers = {i.node_name for i in listener.device.node.get_subscriptions_info_by_topic("/tool/measured_cp")}
        assert readers == {"gfem_haptics"}, readers
        wait_for(lambda: node.stats["poses_received"] > 100, 10, "the renderer's pose counts in the node's")
        assert node.stats["poses_rejected"] == 0, node.stats
        # Its /diagnostics line carries this instrument's own rate counters and latency.
        def counted_line():  # the line is published once a second: the first may predate the poses
            values = {kv.key: kv.value for kv in listener.process_status[-1].values} if listener.process_status else {}
            return values if values and int(values["wrenches"]) > 0 and int(values["poses_received"]) > 0 else None

        wait_for(counted_line, 10, "the process's /diagnostics line with its counts")
        values = counted_line()
        assert float(values["latency_ms_median"]) >= 0.0 and int(values["ticks"]) > 0, values
        assert listener.renderers[child].name == "gfem: haptic renderer"  # its level says whether the steps keep up
        force = listener.forces()[-1]
        assert force[2] > 0.0 and force[2] > 2 * np.hypot(force[0], force[1]), force  # pressed down, pushed up
        fields = adapt.local_model_from_msg(models[-1])
        assert fields["valid"] and np.allclose(fields["position"], [0.0, 0.0, 0.003]) and fields["force"][2] > 0.0
        d = node.diagnostics()
        assert d["wrenches_published"] > 300 and d["haptic_ticks"] > 0 and d["haptic_renderer"] == "process"
        from rclpy.parameter import Parameter

        cap = 0.5 * float(np.linalg.norm(force))  # a parameter change reaches the renderer process
        assert node.set_parameters([Parameter("max_force", value=cap)])[0].successful
        wait_for(lambda: np.linalg.norm(listener.forces(since=time.monotonic() - 0.1)[-1:]) > 0.0
                 and np.all(np.linalg.norm(listener.forces(since=time.monotonic() - 0.1), axis=1) <= cap + 1e-9), 20,
                 "the renderer capping the force at the new max_force")

        killed = time.monotonic()
        os.kill(child, signal.SIGKILL)
        wait_for(lambda: node.haptic_process.restarts == 1, 30, "the renderer restarted")
        after = listener.forces(since=killed)
        norms = np.linalg.norm(after, axis=1)
        assert np.any(norms == 0.0), "the node fades the dead renderer's last wrench to zero"
        first_zero = int(np.argmax(norms == 0.0))
        fade = norms[max(first_zero - 5, 0):first_zero]  # the node's fade's last ticks (of 50)
        assert fade.size == 5 and np.all(np.diff(fade) <= 0.0) and fade[-1] < 0.5 * fade[0], f"a fade over ticks, not a jump: {norms}"
        assert node.haptic_process.last_exit[0] == -signal.SIGKILL
        new = node.haptic_process.pid
        assert new != child
        wait_for(lambda: new in listener.renderers and np.linalg.norm(listener.forces(since=time.monotonic() - 0.2)[-1:]) > 0.0,
                 60, "the new renderer pushing back")
        wait_for(lambda: any(_level(s) == 1 and "restarted 1" in s.message for s in listener.process_status), 10,
                 "the restart on /diagnostics")
        received = node.stats["poses_received"]
        wait_for(lambda: node.stats["poses_received"] > received + 100, 10, "the new renderer's poses added to the totals")
    finally:
        listener.close()
        spinner.shutdown()
        node.destroy_node()
    assert not _pid_alive(new), "the renderer stops with the node"


def _feeding_parent(ros_env, seconds):
    """A stand-in for the simulation: starts the renderer process like the node does and writes a
    1 N model for `seconds` (then stops writing, alive); prints the child's pid."""
    code = textwrap.dedent(f"""
        import logging, sys, time
        import numpy as np
        sys.path.insert(0, {os.path.join(ROOT, "tests")!r})
        from test_haptic_process import _settings, _vector
        from gfem_ros.haptics.process import HapticProcess
        p = HapticProcess("gfem_haptics", "", "/tool/measured_cp", "/tool/contact_wrench", _settings(),
                          lambda msg: None, logging.getLogger("gfem"))
        p.start()
        print(p.pid, flush=True)
        end = time.monotonic() + {seconds}
        while time.monotonic() < end:
            p.write_model(_vector([0.0, 0.0, 1.0]))
            time.sleep(0.01)
        time.sleep(3600)
        """)
    return subprocess.Popen([sys.executable, "-c", code], env=_env(ros_env), stdout=subprocess.PIPE, text=True)


def test_the_childs_wrench_fades_to_zero_when_the_simulation_stalls_or_dies(ros, ros_env):
    """Stalls: the parent stops writing models, the force fades (the model went stale) and the
    renderer says so. Dies: killed, the renderer sees it gone, reports it and exits."""
    listener = Listener(ros, depth=0.001)  # at X0
    parent = _feeding_parent(ros_env, seconds=8.0)
    try:
        child = int(parent.stdout.readline())
        wait_for(lambda: len(listener.forces()) > 200, 60, "wrenches from the renderer")
        wait_for(lambda: np.isclose(listener.forces()[-1][2], 1.0), 10, "the 1 N model rendered")
        wait_for(lambda: listener.forces()[-1][2] == 0.0, 15, "the force faded after the models stopped")
        norms = np.linalg.norm(listener.forces(), axis=1)
        peak = int(np.argmax(norms))
        fade = norms[peak:]
        assert np.all(np.diff(fade[: int(np.argmax(fade == 0.0)) + 1]) <= 1e-12), "a fade, not a jump"
        assert np.sum((fade > 0.05) & (fade < 0.95)) >= 5, "spread over ticks"
        wait_for(lambda: child in listener.renderers and "no new local contact model" in listener.renderers[child].message,
                 5, "the stall on /diagnostics")
        assert _pid_alive(child)

        parent.send_signal(signal.SIGKILL)
        parent.wait()
        wait_for(lambda: _level(listener.renderers[child]) == 2, 10, "the lost simulation on /diagnostics")
        assert "gone" in listener.renderers[child].message
        wait_for(lambda: not _pid_alive(child), 10, "the renderer exiting with its parent")
    finally:
        parent.kill()
        listener.close()


def test_the_child_fades_a_held_force_when_its_parent_is_killed(ros, ros_env):
    listener = Listener(ros, depth=0.001)
    parent = _feeding_parent(ros_env, seconds=3600.0)
    try:
        child = int(parent.stdout.readline())
        wait_for(lambda: len(listener.forces()) > 100 and np.isclose(listener.forces()[-1][2], 1.0), 60, "the 1 N model rendered")
        killed = time.monotonic()
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        wait_for(lambda: not _pid_alive(child), 10, "the renderer exiting")
        time.sleep(0.3)  # the last wrenches in flight
        norms = np.linalg.norm(listener.forces(since=killed), axis=1)
        assert norms.size and norms[-1] == 0.0, "the last wrench is zero"
        assert np.all(np.diff(norms) <= 1e-12) and np.sum((norms > 0.05) & (norms < 0.95)) >= 5, "faded over ticks"
        assert _level(listener.renderers[child]) == 2
    finally:
        parent.kill()
        listener.close()
