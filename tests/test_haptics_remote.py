"""`gfem_haptics`, the renderer beside the device (issue 18, item 2), as its own process over
localhost: it renders the tool/local_model topic at the device's pose, fades when the models
stop, and renders a live node's model (`haptic_renderer: remote`)."""

import os
import subprocess
import sys
import time

import numpy as np
from test_haptic_process import Listener, _env, _vector, X0
from test_node import start_node, wait_for

import msg_adapters as adapt


def _gfem_haptics(ros_env, *params):
    return subprocess.Popen([sys.executable, "-m", "gfem_ros.haptics.remote", "--ros-args", *sum((["-p", p] for p in params), [])],
                            env=_env(ros_env))


def test_gfem_haptics_renders_the_model_topic_and_fades_when_it_stops(ros, ros_env):
    from std_msgs.msg import Float64MultiArray

    renderer = _gfem_haptics(ros_env, "max_force:=5.0", "force_scale:=2.0")
    listener = Listener(ros, depth=0.002)  # 1 mm below X0
    model_pub = listener.device.node.create_publisher(Float64MultiArray, "tool/local_model", 1)
    try:
        def feed(until):  # at the simulation's rate, as the node does
            while not until():
                model_pub.publish(adapt.local_model_msg(_vector([0.0, 0.0, 2.0], k=100.0)))
                time.sleep(0.02)
                assert renderer.poll() is None, "gfem_haptics exited"
            return True

        feed(lambda: len(listener.forces()) > 300 and np.isclose(listener.forces()[-1][2], 4.2))
        # f0 + K (x - x0) = 2 N + 100 N/m x 1 mm, times force_scale 2, in the tool frame (identity).
        assert np.allclose(listener.forces()[-1], [0.0, 0.0, 4.2])
        publishers = listener.device.node.get_publishers_info_by_topic("/tool/contact_wrench")
        assert [p.node_name for p in publishers] == ["gfem_haptics"], "only gfem_haptics' process publishes the wrench"
        wait_for(lambda: listener.forces()[-1][2] == 0.0, 10, "the force faded once the models stopped")
        norms = np.linalg.norm(listener.forces(), axis=1)
        tail = norms[int(np.argmax(norms > 4.19)):]
        assert np.all(np.diff(tail[: int(np.argmax(tail == 0.0)) + 1]) <= 1e-12), "a fade, not a jump"
        wait_for(lambda: any("no new local contact model" in s.message for s in listener.renderers.values()), 5,
                 "the stale model on /diagnostics")
        feed(lambda: np.isclose(listener.forces()[-1][2], 4.2))  # the next model ramps back in
    finally:
        renderer.terminate()
        renderer.wait(timeout=10)
        listener.close()


def test_a_node_with_a_remote_renderer_is_felt_through_gfem_haptics(ros, ros_env):
    """Two processes: the node (here) publishes its step's model and renders nothing itself;
    gfem_haptics renders it at the device's pose."""
    node, spinner = start_node(ros, haptic_renderer="remote")
    renderer = _gfem_haptics(ros_env)
    listener = Listener(ros, depth=0.002)
    try:
        assert node.haptic_process is None and [t.name for t in node._threads] == ["gfem-simulation"]
        wait_for(lambda: len(listener.forces()) > 300 and listener.forces()[-1][2] > 0.0, 60, "wrenches from gfem_haptics pushing back")
        publishers = {p.node_name for p in listener.device.node.get_publishers_info_by_topic("/tool/contact_wrench")}
        assert "gfem_haptics" in publishers
        assert node.diagnostics()["haptic_ticks"] == 0, "the node renders nothing itself"
        force = listener.forces()[-1]
        assert force[2] > 0.0 and force[2] > 2 * np.hypot(force[0], force[1]), force  # pressed down, pushed up
        wait_for(lambda: listener.renderers, 10, "gfem_haptics' diagnostics")
        assert list(listener.renderers) == [renderer.pid] and renderer.pid != os.getpid()
    finally:
        renderer.terminate()
        renderer.wait(timeout=10)
        listener.close()
        spinner.shutdown()
        node.destroy_node()
