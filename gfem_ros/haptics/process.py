"""The node's side of the renderer process: start it, feed it, watch it, stop it.

The child (gfem_ros.haptics.child) runs in its own session (a Ctrl-C in the terminal reaches the
node, which then stops the child so that the force fades out) and gets the node's pid to watch.
A watcher thread of the node, every `WATCH_PERIOD`:
  * drains the child's pose and wrench logs into `record_pose` and `record` (the session
    records what the device sent and got), and reports the child's counts to `on_counts`;
  * notices a child that exited, or stopped ticking for `HANG_TIME` (then kills it): the crash
    is logged and counted for /diagnostics, the node publishes the last wrench the child sent
    fading to zero over the fade time (the device never holds a stale force), and a new child
    starts after `RESTART_DELAY`; its first model ramps in from zero.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np

from gfem_ros.haptics.shared import PRIORITIES, STATES, SharedChannel
from gfem_sim.errors import GfemError
import msg_adapters as adapt

__all__ = ["COUNTS", "HapticProcess", "model_vector"]

COUNTS = ("ticks", "misses", "wrenches", "poses_received", "poses_rejected", "poses_too_old", "pose_resettles")
"""What `HapticProcess.counts` sums over the children: renders, deadline misses, wrenches, and
the poses its gate accepted and refused (too old among them) and the times it re-settled."""

_ROOT = str(Path(__file__).resolve().parents[2])  # where gfem_ros is imported from: the child runs the same code


class HapticProcess:
    """The renderer process of a node. `settings`: gfem_ros.haptics.renderer.renderer_settings;
    `publish_wrench(msg)`: the node's wrench publisher (for the fade after a crash);
    `record(bytes, time_ns)`: records a published wrench, or None; `record_pose`: the same for
    a received pose; `on_counts(counts())`: called by the watcher; `logger`: the node's."""

    WATCH_PERIOD = 0.01  # [s]
    HANG_TIME = 2.0  # [s] without a heartbeat: the child is hung
    RESTART_DELAY = 1.0  # [s]
    FADE_TIME = 0.05  # [s], HapticModel's default fade_time

    def __init__(self, name: str, namespace: str, pose_topic: str, wrench_topic: str, settings: dict,
                 publish_wrench, logger, record=None, record_pose=None, on_counts=None):
        self.name, self.namespace = name, namespace
        self.pose_topic, self.wrench_topic = pose_topic, wrench_topic
        self._settings = dict(settings, log_messages=record is not None)
        self._publish_wrench, self._log, self._record = publish_wrench, logger, record
        self._record_pose, self._on_counts = record_pose, on_counts
        self._settings_lock = threading.Lock()
        self.channel = None
        self.proc = None
        self.restarts = 0
        self.last_exit = None  # (exit code, why) of the last child that ended unasked
        self._base = dict.fromkeys(COUNTS, 0)  # counts of children that ended
        self._model_seq = 0
        self._stopping = threading.Event()
        self._watcher = None
        self._started_at = None

    # -- life cycle ------------------------------------------------------------------------------
    def start(self, timeout: float = 60.0) -> None:
        """Start the child and wait until it renders (its interpreter imports for a few seconds):
        once the node is up, poses get wrenches. GfemError if it exits or does not come up."""
        self.channel = SharedChannel.create()
        self.channel.write_settings(self._settings)
        self._spawn()
        deadline = time.monotonic() + timeout
        while not self._rendering():
            code = self.proc.poll()
            if code is not None or time.monotonic() > deadline:
                if code is None:
                    self.proc.kill()
                self.channel.close()
                self.channel = None
                raise GfemError(f"the haptic renderer process did not start ({'exit code %s' % code if code is not None else 'timed out'}); "
                                "see its messages above, or run the renderer in a thread: -p haptic_renderer:=thread")
            time.sleep(0.01)
        self._watcher = threading.Thread(target=self._watch, name="gfem-haptic-watch", daemon=True)
        self._watcher.start()

    def _rendering(self) -> bool:
        status = self.channel.read_status()
        return status is not None and status["pid"] == self.proc.pid and STATES[int(status["state"])] == "running"

    def _spawn(self) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH", "")) if p)
        cmd = [sys.executable, "-m", "gfem_ros.haptics.child", "--shm", self.channel.name, "--parent", str(os.getpid()),
               "--name", self.name, "--namespace", self.namespace, "--pose", self.pose_topic, "--wrench", self.wrench_topic]
        self.proc = subprocess.Popen(cmd, env=env, start_new_session=True)
        self._started_at = time.monotonic()

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the child to fade out and exit; kill it if it does not; remove the segment."""
        if self.channel is None:
            return
        self._stopping.set()
        if self._watcher is not None:
            self._watcher.join(timeout=timeout)
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._drain()
        if self._on_counts is not None:
            self._on_counts(self.counts())
        self.channel.close()
        self.channel = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    # -- feeding it ------------------------------------------------------------------------------
    def write_model(self, vector) -> None:
        """A step's local contact model (`msg_adapters.local_model_vector`), for the next tick."""
        self._model_seq += 1
        self.channel.model.write(np.concatenate([np.asarray(vector, float), [float(self._model_seq), time.monotonic()]]))

    def configure(self, settings: dict) -> None:
        with self._settings_lock:  # parameter changes come from the executor thread, one writer at a time
            self._settings = dict(settings, log_messages=self._record is not None)
            self.channel.write_settings(self._settings)

    def latest_pose(self):
        """(position [m], quaternion, count, (stamp sec, nanosec)) of the latest pose the
        renderer accepted (scene frame, the node's checks), or None before the first."""
        got = self.channel.pose.read() if self.channel is not None else None
        if got is None or got[1] == 0:
            return None
        v = got[0]
        return v[0:3].copy(), v[3:7].copy(), int(v[9]), (int(v[7]), int(v[8]))

    # -- watching it -----------------------------------------------------------------------------
    def _watch(self) -> None:
        while not self._stopping.wait(self.WATCH_PERIOD):
            self._drain()
            if self._on_counts is not None:
                self._on_counts(self.counts())
            code = self.proc.poll()
            status = self.channel.read_status()
            if code is None:
                beat = status["heartbeat"] if status and status["pid"] == self.proc.pid else self._started_at + 30.0
                if time.monotonic() - beat < self.HANG_TIME:
                    continue
                self.proc.kill()  # alive but not rendering (30 s allowed to start)
                code = self.proc.wait()
                why = f"stopped rendering for {self.HANG_TIME:g} s: killed"
            else:
                why = f"exited with code {code}"
            if self._stopping.is_set():
                return
            self._crashed(code, why, status)

    def _crashed(self, code, why: str, status) -> None:
        self.last_exit = (code, why)
        self._log.error(f"haptic renderer process {self.proc.pid} {why}: fading the force out, restarting it "
                        f"in {self.RESTART_DELAY:g} s")
        if status is not None and status["pid"] == self.proc.pid:
            for k in self._base:
                self._base[k] += int(status[k])
            self._fade(status)
        self.channel.write_status({})  # the next child's counts start from zero (the dead one wrote last)
        if not self._stopping.wait(self.RESTART_DELAY):
            self._spawn()
            self.restarts += 1

    def _fade(self, status: dict) -> None:
        """The child's last wrench, fading to zero over the fade time at its rate."""
        if status["stamp_sec"] == 0 and status["stamp_nanosec"] == 0:
            return  # it never answered a pose: nothing to fade
        force = np.array([status["force_x"], status["force_y"], status["force_z"]])
        torque = np.array([status["torque_x"], status["torque_y"], status["torque_z"]])
        stamp = (int(status["stamp_sec"]), int(status["stamp_nanosec"]))
        period = 1.0 / float(self._settings["haptic_rate_hz"])
        ticks = max(int(round(self.FADE_TIME / period)), 1)
        for k in range(1, ticks + 1):
            s = 1.0 - k / ticks
            msg = adapt.wrench_stamped_msg(s * force, s * torque, 0.0, self._settings["tool_frame"])
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp  # the last answered pose's: stamps never go back
            self._publish_wrench(msg)
            time.sleep(period)

    def _drain(self) -> None:
        if self.channel is None:
            return
        for log, record in ((self.channel.poses, self._record_pose), (self.channel.wrenches, self._record)):
            if record is not None:
                for data, time_ns in log.drain():
                    record(data, time_ns)

    # -- what it reports -------------------------------------------------------------------------
    def counts(self) -> dict:
        """`COUNTS` since the node started (all children), the current child's latency
        (median, p99 [ms]), dissipated energy [J] and status."""
        status = self.channel.read_status() if self.channel is not None else None
        live = status if status is not None and self.proc is not None and status["pid"] == self.proc.pid else None
        d = {k: v + (int(live[k]) if live else 0) for k, v in self._base.items()}
        d["latency_ms_median"] = live["latency_ms_median"] if live else float("nan")
        d["latency_ms_p99"] = live["latency_ms_p99"] if live else float("nan")
        d["dissipated_j"] = live["dissipated_j"] if live else 0.0
        d["state"] = STATES[int(live["state"])] if live else "starting"
        d["model_age_s"] = live["model_age_s"] if live else -1.0
        d["priority"] = PRIORITIES[int(live["priority"])] if live else ""
        return d

    def diagnostic_status(self) -> DiagnosticStatus:
        """The process's line on /diagnostics: alive, its pid, restarts, the last crash."""
        alive = self.proc is not None and self.proc.poll() is None
        c = self.counts()
        status = DiagnosticStatus(name="gfem: haptic process", hardware_id=f"pid {self.pid}")
        if not alive:
            status.level = DiagnosticStatus.ERROR
            status.message = f"renderer process {self.last_exit[1] if self.last_exit else 'not running'}: the force faded; restarting"
        elif self.restarts:
            status.level = DiagnosticStatus.WARN
            status.message = f"renderer process restarted {self.restarts} times (last: {self.last_exit[1]})"
        elif c["state"] == "starting":
            status.level, status.message = DiagnosticStatus.WARN, "renderer process starting"
        else:
            status.level, status.message = DiagnosticStatus.OK, "rendering in its own process"
        values = {"pid": self.pid, "alive": alive, "restarts": self.restarts, "state": c["state"], "priority": c["priority"],
                  # this instrument's own (the node's haptic_* keys are the first instrument's)
                  "ticks": c["ticks"], "wrenches": c["wrenches"], "deadline_misses": c["misses"],
                  "latency_ms_median": f"{c['latency_ms_median']:.3g}", "latency_ms_p99": f"{c['latency_ms_p99']:.3g}",
                  "poses_received": c["poses_received"], "poses_rejected": c["poses_rejected"],
                  "last_exit_code": self.last_exit[0] if self.last_exit else "",
                  "wrenches_logged_dropped": self.channel.wrenches.dropped if self.channel else 0,
                  "poses_logged_dropped": self.channel.poses.dropped if self.channel else 0}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return status


def model_vector(model, valid: bool, resets: int, stamp: float, bounds) -> np.ndarray:
    """The layout's vector (msg_adapters.local_model) of a LocalContactModel."""
    return adapt.local_model_vector(model.position, model.force, model.torque, model.stiffness, model.torque_stiffness,
                                    model.time, stamp, valid, resets, bounds)
