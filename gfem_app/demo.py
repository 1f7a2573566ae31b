"""`gfem demo`: the node on the default scene, driven by the scripted teleop device, for a few
seconds over the real middleware; prints what both sides measured.

The device runs in its own process (as a real one would), so its 1 kHz loop and the node's
threads do not share a Python interpreter.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from gfem_ros.node import GfemNode, prefer_short_gil_slices

log = logging.getLogger("gfem")


def run_demo(duration: float = 6.0, motion: str = "palpate", scene: str = "block", resolution: str = "2000",
             device: str = "cpu", rate_hz: float = 50.0, record: str | None = None) -> dict:
    prefer_short_gil_slices()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init()
    node = None
    try:
        log.info(f"demo: starting gfem_node ({scene}, {resolution} tets, {device}, {rate_hz:g} Hz)")
        overrides = [Parameter("scene", value=scene), Parameter("resolution", value=str(resolution)),
                     Parameter("device", value=device), Parameter("rate_hz", value=float(rate_hz))]
        if record:
            overrides.append(Parameter("record", value=str(record)))
        node = GfemNode(parameter_overrides=overrides)
        node.start()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        log.info(f"demo: scripted device '{motion}' for {duration:g} s")
        lo, hi = node.sim.scene.mesh.bounds
        contact = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]]  # the middle of the top face
        teleop = subprocess.run(
            [sys.executable, "-m", "gfem_ros.teleop", "--ros-args", "-p", f"motion:={motion}",
             "-p", "contact:=[" + ", ".join(f"{c:.6f}" for c in contact) + "]",
             "-p", f"duration:={float(duration)}", "-p", "summary:=true"],
            capture_output=True, text=True, timeout=duration + 60,
        )
        if teleop.returncode != 0:
            raise RuntimeError(f"gfem_teleop failed:\n{teleop.stdout}\n{teleop.stderr}")
        device_side = json.loads(teleop.stdout.strip().splitlines()[-1])
        node_side = node.diagnostics()
        executor.shutdown(timeout_sec=1.0)
        return {"node": node_side, "device": device_side}
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def print_summary(result: dict) -> None:
    n, d = result["node"], result["device"]
    print("gfem demo summary")
    print(f"  simulation   {n['steps']} steps, {n['step_ms_median']:.1f} ms/step median (p99 {n['step_ms_p99']:.1f}), "
          f"real-time factor {n['real_time_factor']:.2f}, deadline misses {n['deadline_misses']}")
    print(f"  haptic loop  {n['haptic_rate_hz']:.0f} Hz, deadline misses {n['haptic_deadline_misses']}; "
          f"pose-to-wrench in the node {n['pose_to_wrench_ms_median']:.2f} ms median (p99 {n['pose_to_wrench_ms_p99']:.2f})")
    print(f"  device       sent {d['poses_published']} poses, got {d['wrenches_received']} wrenches at {d['wrench_rate_hz']:.0f} Hz, "
          f"pose-to-wrench {d['pose_to_wrench_ms_median']:.2f} ms median (p99 {d['pose_to_wrench_ms_p99']:.2f}), "
          f"max force {d['max_force_n']:.3f} N")
    print(f"  surface      {n['meshes_published']} meshes, {n['points_published']} point frames, {n['markers_published']} markers; "
          f"{n['damaged_edges']} damaged edges, last linear residual {n['linear_residual']:.2f}")
