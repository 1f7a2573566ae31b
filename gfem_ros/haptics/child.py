"""The renderer as the node's child process: `python -m gfem_ros.haptics.child` (started by
gfem_ros.haptics.process, not by hand).

Its own interpreter and ROS context: it is the one subscriber to the device pose (its pose gate
is the instrument's; the node steps with the latest pose it accepted) and publishes the wrench,
reading the local contact model and its settings from the node's shared memory
(gfem_ros.haptics.shared) before each render, and writing its status there. It watches its
parent every tick: when the node dies (it is re-parented) or asks it to stop (SIGTERM, SIGINT),
the force fades to zero over the fade time, the loss is reported on /diagnostics, and it exits.
A simulation that stops writing models is caught by the renderer itself: the model goes stale
and the force fades (gfem_sim.haptics.rendering).
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import time

import rclpy
from rclpy.signals import SignalHandlerOptions

from gfem_ros.haptics.renderer import HapticRenderer
from gfem_ros.haptics.shared import PRIORITIES, STATES, SharedChannel
from gfem_ros.realtime import raise_priority
import msg_adapters as adapt
from msg_adapters.local_model import SIZE

_LINGER = 0.1  # [s] zero wrenches published after a fade, before exiting
_GONE = "the simulation process is gone"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    parser = argparse.ArgumentParser(prog="python -m gfem_ros.haptics.child")
    parser.add_argument("--shm", required=True, help="name of the node's shared-memory segment")
    parser.add_argument("--parent", type=int, required=True, help="the node's pid")
    parser.add_argument("--name", default="gfem_haptics")
    parser.add_argument("--namespace", default="")
    parser.add_argument("--pose", required=True, help="resolved pose topic")
    parser.add_argument("--wrench", required=True, help="resolved wrench topic")
    args = parser.parse_args(own)

    channel = SharedChannel.attach(args.shm)
    stop = {"why": None, "at": None}

    def on_signal(signum, _frame):
        stop["why"] = stop["why"] or f"the node stopped the renderer ({signal.Signals(signum).name})"

    # Our own handlers: a stop request fades the force out first, rclpy's would end at once.
    rclpy.init(args=["--ros-args", *argv[len(own) + 1:]], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    renderer = None
    try:
        deadline = time.monotonic() + 30.0
        got = channel.read_settings()
        while got is None:  # the node writes them before it starts us; never absent for long
            if time.monotonic() > deadline or os.getppid() != args.parent:
                print("gfem haptic renderer: no settings in shared memory", file=sys.stderr)
                return 1
            time.sleep(0.01)
            got = channel.read_settings()
        settings, settings_seq = got
        logs = settings.get("log_messages")  # the node records: the poses received, the wrenches published
        renderer = HapticRenderer(args.name, settings, args.pose, args.wrench, args.namespace,
                                  log_wrench=channel.wrenches.append if logs else None, log_pose=channel.poses.append if logs else None)
        asked = settings.get("haptic_priority", "normal")
        renderer.priority = raise_priority(asked)  # after the middleware's threads exist: theirs too
        if asked != "normal" and renderer.priority.startswith("normal"):
            renderer.get_logger().warning(f"haptic renderer at {renderer.priority} priority (README: haptic_priority)")
        gc.freeze()  # what exists now is never collected: shorter collector pauses in the loop
        seen = {"settings": settings_seq, "model_write": 0, "model": None}

        def poll():
            if stop["why"] is None and os.getppid() != args.parent:
                stop["why"] = _GONE
            if stop["why"] is not None and stop["at"] is None:
                stop["at"] = time.monotonic()
                lost = stop["why"] == _GONE
                renderer.fade_out(stop["why"], "parent_lost" if lost else "stopped")
                renderer.publish_diagnostics()
            seq = channel.settings.sequence
            if seq != seen["settings"] and not seq & 1:
                got = channel.read_settings()
                if got is not None:
                    renderer.configure(got[0])
                    seen["settings"] = got[1]
            seq = channel.model.sequence
            if seq != seen["model_write"] and stop["at"] is None:
                got = channel.model.read()
                if got is not None:
                    values, seen["model_write"] = got
                    if values[SIZE] != seen["model"]:  # a new model (not a rewrite of the same)
                        seen["model"] = values[SIZE]
                        renderer.set_model(adapt.local_model_from_vector(values[:SIZE]))

        def keep_going():
            at = stop["at"]
            return at is None or time.monotonic() - at < renderer.haptic.fade_time + _LINGER

        def write_status():
            s = renderer.status()
            s["state"] = STATES.index(s["state"])
            s["priority"] = next((i for i, p in enumerate(PRIORITIES) if renderer.priority.startswith(p)), 0)
            channel.write_status(s)

        renderer.write_status = write_status
        renderer.on_pose = lambda p, q, stamp, count: channel.pose.write([*p, *q, stamp.sec, stamp.nanosec, count])
        renderer.run(keep_going, poll)
        write_status()
        renderer.publish_diagnostics()
        return 0
    finally:
        if renderer is not None:
            renderer.destroy_node()
        rclpy.try_shutdown()
        channel.close()


if __name__ == "__main__":
    sys.exit(main())
