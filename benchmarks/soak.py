"""Soak and burst test of gfem_node over the real middleware.

    python -m benchmarks.soak --duration 600 --out docs/results/soak_cpu

Starts `gfem_node` as a subprocess (block scene, 1k tets, 50 Hz, recording its session to an
MCAP in a temporary folder, so the recorder is soaked too) and, in this process, a device node
that streams PoseStamped on `tool/measured_cp` at 1 kHz (a `gfem_sim.motions` motion,
best-effort depth 1, like a real device driver), sends a short random cut line across the
block's top face every few seconds and calls `/gfem/reset` every minute or so (cuts accumulate
damage: the reset keeps the body in one piece). It listens to `tool/contact_wrench` and
`/diagnostics`.

Every second a sampler records the node process's memory (VmRSS and RssAnon: the heap, which is
what a leak grows; see `proc_status`) and thread count from /proc/<pid>/status, its CPU use, the
wrench receive rate, the node's /diagnostics values, the size of the MCAP file, and the machine's
load and pressure-stall figures (a shared machine's neighbours show there, not in the node).
Memory growth is a straight line fitted after the first 10 % of the soak (the warm-up). After the soak,
two bursts: (a) 10,000 poses as fast as this process can publish them, (b) 100 cut lines in one
second (one in ten malformed, so the rejection path is exercised). After each: is the node
alive, do its wrenches come back at their rate within a few seconds, do its /diagnostics counters
add up, and was every wrench ever received finite. Finally the node gets SIGINT (it closes its
recording) and the MCAP is read back with `gfem_ros.recording.summary` and `read_messages`.

Results go to <out>.json and <out>.png; progress on stderr, a short summary on stdout.
`tests/test_load.py` runs the same harness for ~20 s (the CI variant) through `run()`.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
from pathlib import Path
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from gfem_sim.motions import position
from gfem_ros.recording.reader import read_messages, summary
import msg_adapters as adapt

NODE_PARAMS = ("scene:=block", "resolution:=1000", "rate_hz:=50.0")
DIAG_KEYS = (
    "steps", "deadline_misses", "haptic_deadline_misses", "haptic_rate_hz", "haptic_ticks", "poses_received",
    "poses_rejected", "cuts_received", "cuts_rejected", "cut_edges", "wrenches_published", "resets", "non_finite_steps",
    "step_ms_median", "step_ms_p99", "real_time_factor", "pose_to_wrench_ms_median", "pose_to_wrench_ms_p99",
    "damaged_edges", "topology_version", "rollbacks", "unrecovered_steps", "cuts_missed", "pose_resettles",
)
BLOCK_HALF = 0.05  # the block scene: x, y in [-0.05, 0.05], top face at z = 0


def log(msg: str) -> None:
    print(f"[soak {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# -- the node process ------------------------------------------------------------------------
def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of a process from /proc/<pid>/stat."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return float("nan")


def proc_status(pid: int) -> dict:
    """RSS [MB] and thread count of a process from /proc/<pid>/status (Linux; no psutil).

    rss_mb is VmRSS; anon_mb (RssAnon: heap, stacks, anonymous mmaps) is what a leak grows.
    VmRSS also counts the mapped shared libraries (RssFile: Warp, LLVM, numpy, ... ~150 MB),
    whose clean pages the kernel drops under memory pressure and maps back on use: on a shared
    machine that moves VmRSS by 100+ MB either way without the process doing anything."""
    fields = {"VmRSS:": "rss_mb", "RssAnon:": "anon_mb", "RssFile:": "file_mb"}
    out = {"rss_mb": float("nan"), "anon_mb": float("nan"), "file_mb": float("nan"), "threads": 0}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                key = line.split(None, 1)[0] if line.strip() else ""
                if key in fields:
                    out[fields[key]] = int(line.split()[1]) / 1024.0  # kB
                elif key == "Threads:":
                    out["threads"] = int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        pass
    return out


def pressure() -> dict:
    """Linux pressure stall information (share of the last 10 s some task waited for CPU / all
    tasks stalled on memory): how busy the shared machine was, not the node."""
    out = {}
    for kind, line_kind, key in (("cpu", "some", "psi_cpu_some"), ("memory", "full", "psi_mem_full")):
        try:
            with open(f"/proc/pressure/{kind}") as fh:
                for line in fh:
                    if line.startswith(line_kind):
                        out[key] = float(line.split()[1].split("=")[1])
        except (OSError, IndexError, ValueError):
            pass
    return out


def node_env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def start_node(record: Path | None, log_path: Path, domain: int, params=NODE_PARAMS) -> subprocess.Popen:
    """gfem_node as a user starts it, recording to `record` (None: not); output to `log_path`."""
    args = [sys.executable, "-m", "gfem_ros.node", "--ros-args"]
    for p in (*params, *((f"record:={record}",) if record else ())):
        args += ["-p", p]
    fh = open(log_path, "w")  # a file, not a pipe nobody drains
    repo = Path(__file__).resolve().parents[1]
    return subprocess.Popen(args, env=node_env(domain), stdout=fh, stderr=subprocess.STDOUT, cwd=repo)


def stop_node(proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    """SIGINT (the node closes its recording with summary and footer), then wait."""
    alive = proc.poll() is None
    t0 = time.monotonic()
    if alive:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return {"alive_at_stop": True, "exit_code": proc.returncode, "exit_s": None, "killed": True}
    return {"alive_at_stop": alive, "exit_code": proc.returncode, "exit_s": round(time.monotonic() - t0, 3), "killed": False}


# -- the device (this process) ---------------------------------------------------------------
class Device:
    """A device node on its own executor thread: poses at `rate_hz` from a scripted motion,
    cut lines and resets on request; counts what comes back."""

    def __init__(self, context, motion: str = "drag", rate_hz: float = 1000.0, period: float = 2.0):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PolygonStamped, PoseStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger

        import rclpy

        self.node = rclpy.create_node("gfem_soak_device", context=context)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
        self.pose_pub = self.node.create_publisher(PoseStamped, "tool/measured_cp", qos)
        self.cut_pub = self.node.create_publisher(PolygonStamped, "cut_line", 10)
        self.node.create_subscription(WrenchStamped, "tool/contact_wrench", self._on_wrench, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.reset_client = self.node.create_client(Trigger, "/gfem/reset")
        self._trigger = Trigger
        self.params_client = None
        self.motion, self.rate_hz, self.period = motion, float(rate_hz), float(period)
        self._lock = threading.Lock()  # counters (the executor thread writes them)
        self._stream_lock = threading.Lock()  # the pose stream vs a burst
        self.poses_sent = 0  # stream + bursts
        self.cuts_sent = 0  # all cut lines, bad ones included
        self.bad_cuts_sent = 0
        self.wrenches = 0
        self.non_finite_wrenches = 0
        self.first_non_finite = None
        self.max_force = 0.0
        self.last_wrench = None  # monotonic
        self.diag = {}
        self.diag_level = None
        self.diag_message = ""
        self.diag_time = None  # monotonic arrival of the latest gfem /diagnostics
        self.diag_count = 0
        self.motion_t = 0.0
        self.streaming = threading.Event()
        self.streaming.set()
        self._stop = threading.Event()
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self._spin_until_stopped, name="soak-executor", daemon=True)
        self._spin.start()
        self._stream = threading.Thread(target=self._publish_stream, name="soak-device", daemon=True)
        self._stream.start()

    def _spin_until_stopped(self):
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # context shut down under us at close
                if self._stop.is_set():
                    return
                raise

    # callbacks (executor thread)
    def _on_wrench(self, msg) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        vals = (f.x, f.y, f.z, t.x, t.y, t.z)
        with self._lock:
            self.wrenches += 1
            self.last_wrench = time.monotonic()
            if not all(math.isfinite(v) for v in vals):
                self.non_finite_wrenches += 1
                if self.first_non_finite is None:
                    self.first_non_finite = list(vals)
            else:
                self.max_force = max(self.max_force, math.sqrt(f.x * f.x + f.y * f.y + f.z * f.z))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name != "gfem: simulation":  # the node's; the renderer's lines have other keys
                continue
            d = {}
            for kv in status.values:
                try:
                    d[kv.key] = float(kv.value)
                except ValueError:
                    d[kv.key] = kv.value
            with self._lock:
                self.diag, self.diag_level, self.diag_message = d, int.from_bytes(status.level, "little") if isinstance(status.level, bytes) else int(status.level), status.message
                self.diag_time = time.monotonic()
                self.diag_count += 1

    # the 1 kHz stream (own thread)
    def pose_msg(self, t: float):
        return adapt.pose_stamped_msg(position(self.motion, t, period=self.period), (0.0, 0.0, 0.0, 1.0),
                                      self.node.get_clock().now().to_msg(), "world")

    def _publish_stream(self) -> None:
        # A device driver keeps its own clock: a late tick is sent late, and the schedule holds
        # unless it falls more than 5 periods behind (gfem_ros.rate.FixedRate would restart it and
        # lose the tick, which on a busy machine streams well below 1 kHz).
        # The motion follows the device's clock, `motion_t`, one period per pose sent (a burst
        # advances it by its poses too), so the tool never jumps: the node's pose gate would
        # rightly refuse a jump.
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic() + period
        while not self._stop.is_set():
            remaining = next_tick - time.monotonic()
            if remaining > 0.0 and self._stop.wait(remaining):
                return
            next_tick += period
            if time.monotonic() > next_tick + 5 * period:
                next_tick = time.monotonic() + period
            with self._stream_lock:
                if not self.streaming.is_set():
                    continue
                self.motion_t += period
                self.pose_pub.publish(self.pose_msg(self.motion_t))
            with self._lock:
                self.poses_sent += 1

    def burst(self, count: int) -> tuple[float, float]:
        """`count` poses back to back (the stream paused), continuing the motion 1 ms apart: a
        driver flushing a backlog. Returns (start, end) monotonic times of the publishing."""
        with self._stream_lock:  # the stream thread waits here: nothing interleaves
            msgs = [self.pose_msg(self.motion_t + 1e-3 * (i + 1)) for i in range(count)]  # built before the clock starts
            t0 = time.monotonic()
            for m in msgs:
                self.pose_pub.publish(m)
            end = time.monotonic()
            self.motion_t += 1e-3 * count
        with self._lock:
            self.poses_sent += count
        return t0, end

    # requests (caller's thread)
    def counts(self) -> dict:
        with self._lock:
            return {"wrenches": self.wrenches, "non_finite_wrenches": self.non_finite_wrenches, "poses_sent": self.poses_sent,
                    "cuts_sent": self.cuts_sent, "bad_cuts_sent": self.bad_cuts_sent, "diag_count": self.diag_count}

    def latest_diagnostics(self) -> tuple[dict, float | None]:
        with self._lock:
            return dict(self.diag), self.diag_time

    def send_cut(self, polyline, frame: str = "world", bad: bool = False) -> None:
        from geometry_msgs.msg import Point32, PolygonStamped

        msg = PolygonStamped()
        msg.header.frame_id = frame
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.polygon.points = [Point32(x=float(x), y=float(y), z=float(z)) for x, y, z in np.asarray(polyline, float)]
        self.cut_pub.publish(msg)
        with self._lock:
            self.cuts_sent += 1
            self.bad_cuts_sent += int(bad)

    def reset(self, timeout: float = 30.0) -> dict:
        """Call /gfem/reset; how long the answer took."""
        t0 = time.monotonic()
        if not self.reset_client.wait_for_service(timeout_sec=min(timeout, 10.0)):
            return {"ok": False, "seconds": time.monotonic() - t0, "message": "service not available"}
        future = self.reset_client.call_async(self._trigger.Request())
        while not future.done() and time.monotonic() - t0 < timeout:
            time.sleep(0.005)
        if not future.done():
            future.cancel()
            return {"ok": False, "seconds": time.monotonic() - t0, "message": "no answer"}
        r = future.result()
        return {"ok": bool(r.success), "seconds": time.monotonic() - t0, "message": r.message}

    def query_parameter(self, name: str, timeout: float = 5.0) -> dict:
        """/gfem/get_parameters round trip: does the node's executor answer, and how fast."""
        from rcl_interfaces.srv import GetParameters

        t0 = time.monotonic()
        if self.params_client is None:
            self.params_client = self.node.create_client(GetParameters, "/gfem/get_parameters")
        if not self.params_client.wait_for_service(timeout_sec=timeout):
            return {"ok": False, "seconds": None, "message": "service not available"}
        future = self.params_client.call_async(GetParameters.Request(names=[name]))
        while not future.done() and time.monotonic() - t0 < timeout:
            time.sleep(0.002)
        if not future.done():
            future.cancel()
            return {"ok": False, "seconds": None, "message": f"no answer within {timeout} s"}
        values = future.result().values
        return {"ok": bool(values), "seconds": round(time.monotonic() - t0, 4), "value": values[0].double_value if values else None}

    def wait_for(self, predicate, timeout: float) -> float | None:
        """Seconds until predicate() held, None on timeout."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if predicate():
                return time.monotonic() - t0
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self._stop.set()
        self._stream.join(timeout=5.0)
        self._spin.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


def random_cut(rng: np.random.Generator, margin: float = 0.01) -> np.ndarray:
    """A short (1-3 cm) straight-ish polyline of 2-4 points across the top face, 1 mm above it
    (so the swept cut surface starts outside the body), inside x, y in [-0.05, 0.05]."""
    lo, hi = -BLOCK_HALF + margin, BLOCK_HALF - margin
    start = rng.uniform(lo, hi, 2)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    length = rng.uniform(0.01, 0.03)
    n = int(rng.integers(2, 5))
    s = np.linspace(0.0, length, n)
    xy = start + s[:, None] * np.array([np.cos(angle), np.sin(angle)])
    xy += np.concatenate([[0.0], rng.normal(0.0, 0.001, n - 1)])[:, None] * np.array([-np.sin(angle), np.cos(angle)])
    xy = np.clip(xy, -BLOCK_HALF, BLOCK_HALF)
    return np.column_stack([xy, np.full(n, 0.001)])


# -- sampling --------------------------------------------------------------------------------
class Sampler:
    """Every `interval` s: node RSS and threads, wrench receive rate, poses sent, MCAP size and the
    latest /diagnostics values, tagged with the current phase."""

    def __init__(self, device: Device, pid: int, record: Path, interval: float = 1.0):
        self.device, self.pid, self.record, self.interval = device, pid, Path(record), interval
        self.samples: list[dict] = []
        self.phase = "start"
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def start(self) -> None:
        self.t0 = time.monotonic()
        self._thread.start()

    def _run(self) -> None:
        prev_t, prev = time.monotonic(), self.device.counts()
        prev_cpu, prev_own = cpu_seconds(self.pid), cpu_seconds(os.getpid())
        prev_steps = None
        while not self._stop.wait(self.interval - ((time.monotonic() - self.t0) % self.interval)):
            now, c = time.monotonic(), self.device.counts()
            dt = now - prev_t
            diag, diag_time = self.device.latest_diagnostics()
            try:
                mcap = self.record.stat().st_size
            except OSError:
                mcap = 0
            s = {"t": round(now - self.t0, 3), "phase": self.phase, **proc_status(self.pid),
                 "wrench_rate_hz": (c["wrenches"] - prev["wrenches"]) / dt, "pose_send_rate_hz": (c["poses_sent"] - prev["poses_sent"]) / dt,
                 "wrenches": c["wrenches"], "poses_sent": c["poses_sent"], "non_finite_wrenches": c["non_finite_wrenches"],
                 "mcap_bytes": mcap, "load1": round(os.getloadavg()[0], 2), **pressure(), "diag_age_s": None if diag_time is None else round(now - diag_time, 3)}
            for k in DIAG_KEYS:
                if k in diag:
                    s[k] = diag[k]
            cpu, own = cpu_seconds(self.pid), cpu_seconds(os.getpid())
            s["node_cpu_percent"] = round(100.0 * (cpu - prev_cpu) / dt, 1)  # 100 = one core
            s["device_cpu_percent"] = round(100.0 * (own - prev_own) / dt, 1)
            prev_cpu, prev_own = cpu, own
            steps = diag.get("steps")
            if steps is not None and prev_steps is not None and diag_time is not None:
                # /diagnostics is 1 Hz and its step counter restarts at a reset: steps since then
                s["steps_per_s"] = (steps - prev_steps if steps >= prev_steps else steps) / dt
            prev_steps = steps
            for k, v in diag.items():  # whatever the node reports about its recording queue
                if k.startswith("record") and k != "recording":
                    s[k] = v
            self.samples.append(s)
            prev_t, prev = now, c

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


# -- phases ----------------------------------------------------------------------------------
def wait_until_ready(device: Device, proc: subprocess.Popen, timeout: float = 180.0) -> float:
    """Until the node reports /diagnostics and its wrenches arrive; returns the seconds taken."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"gfem_node exited with {proc.returncode} while starting")
        c = device.counts()
        if c["diag_count"] > 0 and c["wrenches"] > 100:
            return time.monotonic() - t0
        time.sleep(0.05)
    raise RuntimeError(f"gfem_node not ready after {timeout} s (no /diagnostics or wrench)")


def soak(device: Device, proc, duration: float, rng, cut_every: float = 3.0, reset_every: float = 60.0) -> dict:
    """The 1 kHz stream runs; a random cut every `cut_every` s, /gfem/reset every `reset_every` s."""
    t0 = time.monotonic()
    next_cut, next_reset, next_report = t0 + cut_every, t0 + reset_every, t0 + 30.0
    resets, cuts = [], 0
    c0 = device.counts()
    d0, _ = device.latest_diagnostics()
    while time.monotonic() - t0 < duration:
        if proc.poll() is not None:
            break
        now = time.monotonic()
        if now >= next_reset:
            r = device.reset()
            r["t"] = round(now - t0, 3)
            resets.append(r)
            log(f"reset at {r['t']:.0f} s: {'ok' if r['ok'] else 'FAILED'} in {r['seconds'] * 1e3:.0f} ms")
            next_reset += reset_every
            next_cut = max(next_cut, time.monotonic() + 1.0)  # a cut right after the reset, not during
        elif now >= next_cut:
            device.send_cut(random_cut(rng))
            cuts += 1
            next_cut += cut_every
        if now >= next_report:
            d, _ = device.latest_diagnostics()
            st = proc_status(proc.pid)
            log(f"{now - t0:.0f}/{duration:.0f} s: RSS {st['rss_mb']:.1f} MB (anon {st['anon_mb']:.1f}), {st['threads']} threads, "
                f"{device.counts()['wrenches'] - c0['wrenches']} wrenches, steps {d.get('steps')}, "
                f"deadline misses {d.get('deadline_misses')}, step {d.get('step_ms_median')} ms")
            next_report += 30.0
        time.sleep(0.01)
    elapsed = time.monotonic() - t0
    c1 = device.counts()
    d1, _ = device.latest_diagnostics()
    return {"duration_s": round(elapsed, 3), "cuts_sent": cuts, "resets": resets,
            "wrenches_received": c1["wrenches"] - c0["wrenches"], "poses_sent": c1["poses_sent"] - c0["poses_sent"],
            "diagnostics_start": {k: d0.get(k) for k in DIAG_KEYS}, "diagnostics_end": {k: d1.get(k) for k in DIAG_KEYS}}


def _fresh_diagnostics(device: Device, after: float, timeout: float = 5.0) -> tuple[dict, float | None]:
    """The first /diagnostics report produced after monotonic time `after` (the node reports at
    1 Hz; one published at `after` may still be in flight), and how long it took to arrive."""
    got = device.wait_for(lambda: (device.latest_diagnostics()[1] or 0.0) > after + 0.05, timeout)
    return device.latest_diagnostics()[0], got


def _rate_over(device: Device, seconds: float) -> float:
    c0, t0 = device.counts()["wrenches"], time.monotonic()
    time.sleep(seconds)
    return (device.counts()["wrenches"] - c0) / (time.monotonic() - t0)


def _recovery(device: Device, proc, end: float, rate_before: float, window: float = 2.0, within: float = 5.0) -> dict:
    """After a burst that ended at monotonic `end`: the node alive, its next wrench, a parameter
    service round trip, its next /diagnostics report, and the wrench rate over the first `window`
    s (from at most `within` s after the burst) that reaches half the rate before it."""
    waited = device.wait_for(lambda: (device.last_wrench or 0.0) > end, within)
    first_wrench = None if waited is None else time.monotonic() - end
    answer = device.query_parameter("rate_hz", within)  # a service round trip through its executor
    diag, diag_s = _fresh_diagnostics(device, end, within)
    # the rate must be back to at least half the pre-burst rate within `within` s
    rate = 0.0
    while time.monotonic() - end < within + window:
        rate = _rate_over(device, window)
        if rate >= 0.5 * rate_before:
            break
    return {"alive": proc.poll() is None, "first_wrench_after_s": None if first_wrench is None else round(first_wrench, 3),
            "next_diagnostics_s": None if diag_s is None else round(diag_s, 3), "answer": answer, "wrench_rate_after_hz": round(rate, 1),
            "rate_window_end_s": round(time.monotonic() - end, 2),  # the rate is over the `window` s before this
            "diagnostics": {k: diag.get(k) for k in DIAG_KEYS}}


def burst_poses(device: Device, proc, count: int = 10_000) -> dict:
    """`count` valid poses as fast as this process publishes them (the regular stream paused):
    a device driver flushing a 10 s backlog of its motion (Device.burst)."""
    rate_before = _rate_over(device, 2.0)
    diag0, _ = _fresh_diagnostics(device, time.monotonic())
    sent0 = device.counts()["poses_sent"]
    t0, end = device.burst(count)
    rec = _recovery(device, proc, end, rate_before)
    d1, _ = _fresh_diagnostics(device, time.monotonic())  # a report after the stream resumed too
    sent = device.counts()["poses_sent"] - sent0
    received = d1.get("poses_received", 0) - diag0.get("poses_received", 0)
    rejected = d1.get("poses_rejected", 0) - diag0.get("poses_rejected", 0)
    out = {"poses": count, "publish_s": round(end - t0, 3), "publish_rate_hz": round(count / (end - t0)),
           "wrench_rate_before_hz": round(rate_before, 1), **rec,
           "poses_sent_in_window": sent, "poses_received_in_window": received, "poses_rejected_in_window": rejected,
           # best effort, depth 1: the node skips poses while busy, and never counts more than were
           # sent. The burst plays 10 s of motion in well under a second, so two poses the node
           # takes in a row can be > max_pose_jump apart: its pose gate may refuse some (counted
           # as rejected; the reasons are in node_log.warning_kinds).
           "counters_consistent": bool(0 < received and received + rejected <= sent)}
    out["ok"] = bool(out["alive"] and out["counters_consistent"] and out["first_wrench_after_s"] is not None and out["answer"]["ok"]
                     and out["next_diagnostics_s"] is not None and out["wrench_rate_after_hz"] >= 0.5 * rate_before)
    return out


def burst_cuts(device: Device, proc, rng, count: int = 100, seconds: float = 1.0, bad_every: int = 10) -> dict:
    """`count` cut lines evenly over `seconds`; every `bad_every`-th one malformed (alternately a
    single point and another frame), which the node must count as rejected."""
    reset0 = device.reset()  # start from an intact body: the burst alone cuts it up
    rate_before = _rate_over(device, 2.0)
    diag0, _ = _fresh_diagnostics(device, time.monotonic())
    good = bad = 0
    t0 = time.monotonic()
    for i in range(count):
        while time.monotonic() < t0 + i * seconds / count:
            time.sleep(0.0005)
        if bad_every and i % bad_every == bad_every - 1:
            if (i // bad_every) % 2 == 0:
                device.send_cut(random_cut(rng)[:1], bad=True)  # one point: not a line
            else:
                device.send_cut(random_cut(rng), frame="map", bad=True)  # not world_frame
            bad += 1
        else:
            device.send_cut(random_cut(rng))
            good += 1
    end = time.monotonic()
    rec = _recovery(device, proc, end, rate_before)

    def counted():
        d, _ = device.latest_diagnostics()
        return (d.get("cuts_received", 0) - diag0.get("cuts_received", 0)) + (d.get("cuts_rejected", 0) - diag0.get("cuts_rejected", 0)) >= count

    def cut():  # the node applies queued cut lines at its next step, which may be seconds away on a loaded CPU
        d, _ = device.latest_diagnostics()
        return d.get("cut_edges", 0) > diag0.get("cut_edges", 0)

    all_counted_s = device.wait_for(counted, 10.0)
    cut_s = device.wait_for(cut, 30.0)
    d1, _ = _fresh_diagnostics(device, time.monotonic())
    received = d1.get("cuts_received", 0) - diag0.get("cuts_received", 0)
    rejected = d1.get("cuts_rejected", 0) - diag0.get("cuts_rejected", 0)
    reset1 = device.reset()  # answers, and leaves an intact body behind
    out = {"cuts": count, "good": good, "bad": bad, "publish_s": round(end - t0, 3), "reset_before": reset0,
           "wrench_rate_before_hz": round(rate_before, 1), **rec, "all_counted_after_s": all_counted_s, "edges_cut_after_s": cut_s,
           "cuts_received": received, "cuts_rejected": rejected, "cuts_lost": count - received - rejected,
           "cut_edges": d1.get("cut_edges", 0) - diag0.get("cut_edges", 0),
           "damaged_edges_after": d1.get("damaged_edges"), "reset_after": reset1,
           # never more counted than sent, none of the good ones rejected nor a bad one accepted
           # (as far as counters can tell); lossless: every cut line reached the node's callback
           "counters_consistent": bool(0 < received <= good and rejected <= bad),
           "lossless": bool(received == good and rejected == bad)}
    out["ok"] = bool(out["alive"] and out["counters_consistent"] and out["first_wrench_after_s"] is not None and out["answer"]["ok"]
                     and out["wrench_rate_after_hz"] >= 0.5 * rate_before and reset1["ok"] and reset1["seconds"] < 5.0)
    return out


# -- analysis --------------------------------------------------------------------------------
def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {}
    return {"mean": round(float(x.mean()), 2), "median": round(float(np.median(x)), 2), "p5": round(float(np.percentile(x, 5)), 2),
            "min": round(float(x.min()), 2), "max": round(float(x.max()), 2)}


def analyse(samples: list[dict], warmup_fraction: float = 0.1) -> dict:
    """Memory growth, thread count, wrench rate and deadline misses over the soak samples."""
    s = [x for x in samples if x["phase"] == "soak"]
    if len(s) < 3:
        return {"error": f"only {len(s)} soak samples"}
    t = np.array([x["t"] for x in s])
    t = t - t[0]
    keep = t >= warmup_fraction * t[-1]

    def memory(key, end_value):
        v = np.array([x[key] for x in s], float)
        vk = v[keep]
        slope = float(np.polyfit(t[keep] / 60.0, vk, 1)[0]) if keep.sum() >= 2 else float("nan")
        return {"first": round(float(v[0]), 2), "after_warmup": round(float(vk[0]), 2), "last": round(float(v[-1]), 2),
                "max": round(float(v.max()), 2), "growth_after_warmup_mb": round(float(vk[-1] - vk[0]), 2),
                "range_after_warmup_mb": round(float(vk.max() - vk.min()), 2), "slope_mb_per_min": round(slope, 4),
                "end_of_run": round(end_value, 2), "growth_to_end_of_run_mb": round(end_value - float(vk[0]), 2),
                "max_of_run": round(max(float(x[key]) for x in samples), 2)}

    minutes = (t[-1] - t[0]) / 60.0

    def per_minute(key):
        v = [x.get(key) for x in s]
        v = [(ti, vi) for ti, vi in zip(t, v) if vi is not None]
        if len(v) < 2 or minutes <= 0:
            return None, None
        # counters restart with nothing (the node's misses never reset); total over the soak
        total = v[-1][1] - v[0][1]
        return total, total / ((v[-1][0] - v[0][0]) / 60.0)

    misses, misses_pm = per_minute("deadline_misses")
    hmisses, hmisses_pm = per_minute("haptic_deadline_misses")
    poses_recv, _ = per_minute("poses_received")
    mcap = np.array([x["mcap_bytes"] for x in s], float)
    mcap_rate = np.diff(mcap) / np.diff(t) if len(s) > 1 else np.zeros(0)
    # a recording that falls behind shows as a file growing slower and slower: compare halves
    half = len(mcap_rate) // 2
    wr = np.array([x["wrench_rate_hz"] for x in s[1:]])
    return {
        "samples": len(s), "minutes": round(minutes, 3), "warmup_s": round(float(warmup_fraction * t[-1]), 1),
        # end_of_run: the last sample, after the bursts too
        "anon_mb": memory("anon_mb", float(samples[-1]["anon_mb"])),  # the leak measure (see proc_status)
        "rss_mb": memory("rss_mb", float(samples[-1]["rss_mb"])),
        "threads": {"min": int(min(x["threads"] for x in s)), "max": int(max(x["threads"] for x in s))},
        "wrench_rate_hz": _stats(wr),
        "pose_send_rate_hz": _stats([x["pose_send_rate_hz"] for x in s[1:]]),
        "deadline_misses": misses, "deadline_misses_per_min": None if misses_pm is None else round(misses_pm, 2),
        "haptic_deadline_misses": hmisses, "haptic_deadline_misses_per_min": None if hmisses_pm is None else round(hmisses_pm, 2),
        "poses_received": poses_recv,
        "step_ms_median": _stats([x.get("step_ms_median", np.nan) for x in s]),
        "step_ms_p99": _stats([x.get("step_ms_p99", np.nan) for x in s]),
        "pose_to_wrench_ms_median": _stats([x.get("pose_to_wrench_ms_median", np.nan) for x in s]),
        "mcap_mb": round(float(mcap[-1]) / 1e6, 2),
        "mcap_rate_kb_s": {"first_half": round(float(mcap_rate[:half].mean()) / 1e3, 1) if half else None,
                           "second_half": round(float(mcap_rate[half:].mean()) / 1e3, 1) if half else None},
        "non_finite_wrenches": int(s[-1]["non_finite_wrenches"]),
        "diagnostics_stale_max_s": max((x["diag_age_s"] or 0.0) for x in s),
        "sample_gap_max_s": round(float(np.diff(t).max()), 3),  # > 1 s: this process (the machine) stalled
        "load1": _stats([x["load1"] for x in s]),
        "psi_cpu_some_pct": _stats([x.get("psi_cpu_some", np.nan) for x in s]),
        "psi_mem_full_pct": _stats([x.get("psi_mem_full", np.nan) for x in s]),
        "node_cpu_percent": _stats([x["node_cpu_percent"] for x in s[1:]]),
        "device_cpu_percent": _stats([x["device_cpu_percent"] for x in s[1:]]),
        "steps_per_s": _stats([x.get("steps_per_s", np.nan) for x in s[1:]]),
    }


def check_recording(path: Path, published: dict | None = None) -> dict:
    """Read the finished recording back: summary (footer, counts) and every message in order."""
    t0 = time.monotonic()
    try:
        s = summary(path)
        n = 0
        for _ in read_messages(path):
            n += 1
    except Exception as e:  # a recording that does not read back is a result, not a crash
        return {"reads_back": False, "error": f"{type(e).__name__}: {e}"}
    counts = {t: v["count"] for t, v in s["topics"].items()}
    out = {"reads_back": bool(n == s["message_count"] and not s["truncated"] and not s.get("errors")),
           "truncated": s["truncated"], "errors": s.get("errors", []), "message_count": s["message_count"], "messages_read": n,
           "bytes": path.stat().st_size, "read_s": round(time.monotonic() - t0, 2), "topics": counts}
    if published:
        # what the node counted as published vs recorded (the recorder drops beyond its queue bound)
        out["wrenches_published"] = published.get("wrenches_published")
        out["wrenches_recorded"] = counts.get("/tool/contact_wrench")
        out["poses_received_plus_rejected"] = (published.get("poses_received") or 0) + (published.get("poses_rejected") or 0)
        out["poses_recorded"] = counts.get("/tool/measured_cp")
    return out


# -- the whole run ---------------------------------------------------------------------------
def run(duration: float = 600.0, domain: int = 77, seed: int = 0, cut_every: float = 3.0, reset_every: float = 60.0,
        motion: str = "drag", bursts: bool = True, workdir: Path | None = None, warmup_fraction: float = 0.1,
        record: bool = True, pose_rate_hz: float = 1000.0, settle_s: float = 3.0) -> dict:
    """Start the node, soak it for `duration` s, burst it, stop it and read its recording back."""
    import rclpy
    from rclpy.context import Context

    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="gfem_soak_")
        workdir = Path(tmp.name)
    workdir = Path(workdir)
    record_path, node_log = workdir / "soak.mcap", workdir / "gfem_node.log"
    env_before = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH")}
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # read by rclpy.init below
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    rng = np.random.default_rng(seed)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)  # as the node does: the 1 kHz stream thread must get the GIL on time
    results = {"config": {"duration_s": duration, "node_params": list(NODE_PARAMS) + (["record:=<tmp>/soak.mcap"] if record else []),
                          "motion": motion, "pose_rate_hz": pose_rate_hz, "cut_every_s": cut_every, "reset_every_s": reset_every,
                          "seed": seed, "domain": domain, "warmup_fraction": warmup_fraction},
               "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
                           "load_avg_start": os.getloadavg()}}
    t_start = time.monotonic()
    log(f"starting gfem_node (domain {domain})" + (f", recording to {record_path}" if record else ", not recording"))
    proc = start_node(record_path if record else None, node_log, domain)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    device = sampler = None
    try:
        device = Device(context, motion=motion, rate_hz=pose_rate_hz or 1000.0)
        if not pose_rate_hz:
            device.streaming.clear()  # no stream: the node renders at its parked tool pose
        results["startup_s"] = round(wait_until_ready(device, proc), 2)
        log(f"node ready after {results['startup_s']} s; soaking for {duration:g} s")
        sampler = Sampler(device, proc.pid, record_path)
        sampler.start()
        sampler.phase = "soak"
        results["soak"] = soak(device, proc, duration, rng, cut_every, reset_every)
        results["alive_after_soak"] = proc.poll() is None
        if bursts and proc.poll() is None:
            sampler.phase = "burst_poses"
            log("burst: 10,000 poses")
            results["burst_poses"] = burst_poses(device, proc)
            log(f"  {json.dumps({k: results['burst_poses'][k] for k in ('ok', 'publish_s', 'wrench_rate_before_hz', 'wrench_rate_after_hz', 'poses_received_in_window', 'poses_sent_in_window')})}")
            if proc.poll() is None:
                sampler.phase = "burst_cuts"
                log("burst: 100 cut lines in 1 s")
                results["burst_cuts"] = burst_cuts(device, proc, rng)
                log(f"  {json.dumps({k: results['burst_cuts'][k] for k in ('ok', 'cuts_received', 'cuts_rejected', 'cuts_lost', 'wrench_rate_after_hz', 'cut_edges')})}")
            sampler.phase = "after"
            time.sleep(settle_s)
        results["alive_at_end"] = proc.poll() is None
        results["non_finite_wrenches"] = device.non_finite_wrenches
        results["first_non_finite_wrench"] = device.first_non_finite
        results["max_force_n"] = round(device.max_force, 4)
        results["last_diagnostics"], _ = device.latest_diagnostics()
        results["last_diagnostics_level"], results["last_diagnostics_message"] = device.diag_level, device.diag_message
    finally:
        if sampler is not None:
            sampler.stop()
        # a thread of the node that died shows here (the process may live on without it)
        results["tracebacks_before_stop"] = node_log.read_text(errors="replace").count("Traceback") if node_log.exists() else 0
        results["stop"] = stop_node(proc)
        if device is not None:
            device.close()
        rclpy.try_shutdown(context=context)
        sys.setswitchinterval(switch)
        for k, v in env_before.items():  # leave the caller's environment as it was
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    results["samples"] = sampler.samples if sampler is not None else []
    results["analysis"] = analyse(results["samples"], warmup_fraction)
    text = node_log.read_text(errors="replace") if node_log.exists() else ""
    lines = text.splitlines()
    first_tb = next((i for i, line in enumerate(lines) if line.startswith("Traceback")), None)
    kinds = collections.Counter()
    for line in lines:
        if "[WARN]" in line or "[ERROR]" in line:
            msg = line.split("]: ", 1)[-1]
            kinds[re.sub(r"-?\d+(\.\d+)?", "#", msg)[:160]] += 1  # numbers out: one entry per kind
    results["node_log"] = {"tracebacks": text.count("Traceback"), "warnings": text.count("[WARN]"), "errors": text.count("[ERROR]"),
                           "warning_kinds": dict(kinds.most_common(20)),  # log lines are throttled to 1/s per kind
                           "first_traceback": [] if first_tb is None else lines[first_tb:first_tb + 60],
                           "tail": lines[-15:]}
    if not record:
        results["recording"] = {"reads_back": None, "error": "not recording (record=False)"}
    elif record_path.exists():
        log("reading the recording back")
        results["recording"] = check_recording(record_path, results.get("last_diagnostics"))
    else:
        results["recording"] = {"reads_back": False, "error": "no recording file"}
    results["wall_s"] = round(time.monotonic() - t_start, 1)
    results["machine"]["load_avg_end"] = os.getloadavg()
    if tmp is not None:
        tmp.cleanup()
    return results


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = results["samples"]
    if not s:
        return
    t = np.array([x["t"] for x in s]) / 60.0
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    ax[0].plot(t, [x["rss_mb"] for x in s], label="VmRSS", lw=0.9)
    ax[0].plot(t, [x["anon_mb"] for x in s], label="RssAnon (heap)", lw=1.2)
    ax[0].set_ylabel("node memory [MB]")
    ax[0].set_ylim(0, None)
    ax[0].legend(loc="center left", fontsize=8)
    a2 = ax[0].twinx()
    a2.plot(t, [x["threads"] for x in s], color="tab:gray", lw=0.8, label="threads")
    a2.set_ylabel("threads")
    r = results.get("analysis", {}).get("anon_mb", {})
    ax[0].set_title(f"gfem_node soak: block 1k tets, 50 Hz, 1 kHz poses + cuts, recording\n"
                    f"(RssAnon slope {r.get('slope_mb_per_min', float('nan')):.3g} MB/min after warm-up; "
                    f"shaded: bursts; grey lines: resets)", fontsize=10)
    ax[1].plot(t, [x["wrench_rate_hz"] for x in s], lw=0.7, label="wrenches received")
    ax[1].plot(t, [x["pose_send_rate_hz"] for x in s], lw=0.7, alpha=0.7, label="poses sent (stream)")
    ax[1].set_ylabel("rate [Hz]")
    ax[1].set_ylim(0, 1300)
    ax[1].legend(loc="lower left", fontsize=8)

    def deltas(key):
        v = np.array([x.get(key, np.nan) for x in s], float)
        d = np.diff(v, prepend=v[0])
        return np.where(np.isfinite(d), d, 0.0)

    ax[2].plot(t, deltas("haptic_deadline_misses"), lw=0.8, color="tab:orange", label="haptic misses / s (of 1000 ticks)")
    ax[2].set_ylabel("haptic deadline misses / s")
    ax[2].set_ylim(0, 1000)
    a4 = ax[2].twinx()
    a4.plot(t, deltas("deadline_misses"), lw=0.8, color="tab:blue", label="simulation misses / s")
    a4.plot(t, [x.get("steps_per_s", np.nan) for x in s], lw=0.8, color="tab:green", alpha=0.7, label="simulation steps / s (50 asked)")
    a4.set_ylim(0, 55)
    a4.set_ylabel("simulation, per s")
    h1, l1 = ax[2].get_legend_handles_labels()
    h2, l2 = a4.get_legend_handles_labels()
    ax[2].legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8, ncol=3)
    ax[3].plot(t, np.array([x["mcap_bytes"] for x in s]) / 1e6, label="MCAP size")
    ax[3].set_ylabel("recording [MB]")
    a3 = ax[3].twinx()
    a3.plot(t, [x.get("step_ms_median", np.nan) for x in s], color="tab:orange", lw=0.8)
    a3.set_ylabel("step ms (median)", color="tab:orange")
    ax[3].set_xlabel("time [min]")
    for r in results.get("soak", {}).get("resets", []):
        for a in ax:
            a.axvline((s[0]["t"] + r["t"]) / 60.0, color="k", lw=0.4, alpha=0.3)
    for phase, color in (("burst_poses", "tab:red"), ("burst_cuts", "tab:purple")):
        ts = [x["t"] / 60.0 for x in s if x["phase"] == phase]
        if ts:
            for a in ax:
                a.axvspan(min(ts), max(ts), color=color, alpha=0.15)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_lines(r: dict) -> list[str]:
    a = r.get("analysis", {})
    anon, rss, wr = a.get("anon_mb", {}), a.get("rss_mb", {}), a.get("wrench_rate_hz", {})
    lines = [
        f"soak {r['config']['duration_s']:g} s: node {'alive' if r.get('alive_after_soak') else 'DEAD'}; "
        f"RssAnon {anon.get('after_warmup')} -> {anon.get('last')} MB after warm-up (slope {anon.get('slope_mb_per_min')} MB/min, "
        f"{anon.get('growth_to_end_of_run_mb')} MB to the end of the run); VmRSS {rss.get('after_warmup')} -> {rss.get('last')} MB; "
        f"threads {a.get('threads')}",
        f"wrench rate {wr}; deadline misses {a.get('deadline_misses')} ({a.get('deadline_misses_per_min')}/min), "
        f"haptic {a.get('haptic_deadline_misses')} ({a.get('haptic_deadline_misses_per_min')}/min); "
        f"step {a.get('step_ms_median', {}).get('median')} ms median",
        f"non-finite wrenches {r.get('non_finite_wrenches')}; recording {r.get('recording', {}).get('message_count')} messages, "
        f"{a.get('mcap_mb')} MB, reads back: {r.get('recording', {}).get('reads_back')}; stop {r.get('stop')}",
    ]
    for k in ("burst_poses", "burst_cuts"):
        if k in r:
            b = r[k]
            lines.append(f"{k}: ok {b['ok']}, alive {b['alive']}, rate {b['wrench_rate_before_hz']} -> {b['wrench_rate_after_hz']} Hz, "
                         f"answers in {b['answer'].get('seconds')} s, counters consistent {b['counters_consistent']}"
                         + (f", cut lines lost {b['cuts_lost']:g} of {b['cuts']}" if k == "burst_cuts" else
                            f", received {b['poses_received_in_window']:g} / rejected {b['poses_rejected_in_window']:g} of {b['poses_sent_in_window']} sent"))
    return lines


def write_json(results: dict, path: Path) -> None:
    """Indented, except the samples: one line each."""
    rest = {k: v for k, v in results.items() if k != "samples"}
    text = json.dumps(rest, indent=1, default=float)
    samples = ",\n  ".join(json.dumps(x, default=float) for x in results.get("samples", []))
    Path(path).write_text(text[:-2] + ',\n "samples": [\n  ' + samples + "\n ]\n}\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="soak seconds (default 600)")
    ap.add_argument("--out", default="docs/results/soak_cpu", help="writes OUT.json and OUT.png")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "77")), help="ROS_DOMAIN_ID (1..101)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cut-every", type=float, default=3.0)
    ap.add_argument("--reset-every", type=float, default=60.0)
    ap.add_argument("--motion", default="drag")
    ap.add_argument("--no-bursts", action="store_true")
    ap.add_argument("--pose-rate", type=float, default=1000.0, help="device stream rate [Hz] (0: no stream)")
    ap.add_argument("--no-record", action="store_true", help="the node does not record (to measure what recording costs)")
    args = ap.parse_args(argv)
    if not 1 <= args.domain <= 101:
        ap.error("--domain must be within 1..101 (higher ids break Fast DDS discovery between processes)")
    r = run(args.duration, args.domain, args.seed, args.cut_every, args.reset_every, args.motion, not args.no_bursts,
            record=not args.no_record, pose_rate_hz=args.pose_rate)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(r, out.with_suffix(".json"))
    plot(r, out.with_suffix(".png"))
    print("\n".join(summary_lines(r)))
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.png')}")
    ok = r.get("alive_at_end") and not r.get("non_finite_wrenches") and r.get("recording", {}).get("reads_back") is not False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
