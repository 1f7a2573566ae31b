"""`gfem bench haptics`: what a 1 kHz device gets from the running node.

    gfem bench haptics --renderers process,thread --conditions idle,burner --out h.json --png h.png

For each renderer (`haptic_renderer`: process, thread) the node is started as a user starts it
(`gfem_node --params-file config/gfem.yaml`, its defaults: block 5k tets at 100 Hz, plus
`--node-param` overrides); for each condition (idle; burner: a process spinning on CPU 0) the
scripted device `gfem_teleop` runs in its own process at 1 kHz with the `press` motion (the
5 mm sphere `--depth` into the top face over 1 s, then held still) for `--duration` seconds.
From every wrench the device got (its trace):
  * the wrench rate at the device (wrenches / s over the run);
  * pose-to-wrench latency: the device's clock at arrival minus the stamp of the pose the wrench
    answers (same host, same clock), median / p99 / max, from `--settle` s on (past discovery);
  * held-pose force jitter: over the hold, from `--settle` s after the press ended, the force
    magnitude's largest deviation from its median (`held_jitter`, the target's measure), its
    standard deviation (`held_jitter_rms`), the largest change between two consecutive
    wrenches (`held_tick_change`) and the largest deviation from the force's 100-wrench moving
    median (`held_jitter_hf`: what the rendering adds at the tick scale, without the simulated
    tissue's own slow settling), each relative to the median force;
  * non-finite wrenches; and the node's own /diagnostics at the end (real-time factor, step
    time, haptic rate, its latency from pose arrival to publish).
Targets (issue 18): >= 950 wrenches/s, latency median <= 1.5 ms and p99 <= 5 ms, jitter <= 5 %.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.ndimage import median_filter

from gfem_app.bench.common import add_output_arguments, log, write_outputs
from gfem_sim.errors import GfemError

__all__ = ["add_parser", "bench_haptics", "main", "markdown_table", "write_png"]

TARGETS = {"wrench_rate_hz": 950.0, "latency_ms_median": 1.5, "latency_ms_p99": 5.0, "held_jitter": 0.05}
_BURNER = "import os\nos.sched_setaffinity(0, {0})\nwhile True:\n    pass\n"


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        model = ""
    return f"{model or 'cpu'}, {os.cpu_count()} cores"


def _wait_for_diagnostics(env, node, timeout: float) -> dict:
    """The node's first /diagnostics values (it is up), read by a listener of our own."""
    code = ("import rclpy, json, sys, time\n"
            "from diagnostic_msgs.msg import DiagnosticArray\n"
            "rclpy.init(); n = rclpy.create_node('bench_listener'); got = []\n"
            "n.create_subscription(DiagnosticArray, '/diagnostics', lambda m: got.extend(s for s in m.status if s.name == 'gfem: simulation'), 10)\n"
            f"end = time.monotonic() + {timeout}\n"
            "while not got and time.monotonic() < end: rclpy.spin_once(n, timeout_sec=0.2)\n"
            "print(json.dumps({kv.key: kv.value for kv in got[-1].values}) if got else '{}')\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout + 30)
    if node.poll() is not None:
        raise RuntimeError(f"gfem_node exited with code {node.returncode} before it was up")
    return json.loads(out.stdout.strip().splitlines()[-1]) if out.stdout.strip() else {}


def _nodes_on(env, domain: int) -> list[str]:
    """The ROS node names on `domain` (localhost), besides the probe's own."""
    code = ("import rclpy, time, json\nrclpy.init(); n = rclpy.create_node('gfem_bench_probe'); time.sleep(2.5)\n"
            "print(json.dumps([x for x in n.get_node_names() if x != 'gfem_bench_probe']))\n")
    out = subprocess.run([sys.executable, "-c", code], env={**env, "ROS_DOMAIN_ID": str(domain)}, capture_output=True,
                         text=True, timeout=60)
    return json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 and out.stdout.strip() else ["?"]


def _free_domain(env) -> int:
    """A ROS domain no other node uses now: a device matched with another test's node would get
    its wrenches too (domains 1-101, as the tests pick theirs)."""
    rng = np.random.default_rng()
    for domain in rng.permutation(np.arange(1, 102))[:20]:
        if not _nodes_on(env, int(domain)):
            return int(domain)
    raise RuntimeError("no free ROS domain found in 20 tries (pass --domain-id)")


def _analyse(trace: dict, duration: float, settle: float, press_end: float) -> dict:
    arrival = np.array(trace["arrival"])
    age = np.array(trace["age_ms"])
    stamp = np.array(trace["stamp"]) - trace["t0"]  # [s] into the motion of the pose each answers
    force = np.array(trace["force"], float).reshape(-1, 3)
    if arrival.size < 2:
        return {"wrenches_received": int(arrival.size)}
    measured = stamp >= settle
    held = stamp >= press_end + settle
    norms = np.linalg.norm(force, axis=1)
    h = norms[held]
    median = float(np.median(h)) if h.size else float("nan")
    span = arrival[measured][-1] - arrival[measured][0] if measured.sum() > 1 else 0.0
    a = age[measured]
    return {
        "wrenches_received": int(arrival.size),
        "wrench_rate_hz": float((measured.sum() - 1) / span) if span > 0 else 0.0,
        "latency_ms_median": float(np.median(a)), "latency_ms_p99": float(np.percentile(a, 99)), "latency_ms_max": float(a.max()),
        "held_force_n": median,
        "held_jitter": float(np.abs(h - median).max() / median) if h.size and median > 0 else None,
        "held_jitter_rms": float(h.std() / median) if h.size and median > 0 else None,
        "held_tick_change": float(np.abs(np.diff(h)).max() / median) if h.size > 1 and median > 0 else None,
        "held_jitter_hf": (float(np.abs(h - median_filter(h, size=101, mode="nearest")).max() / median)
                           if h.size > 101 and median > 0 else None),
        "non_finite_wrenches": int(np.sum(~np.isfinite(force).all(axis=1))),
        # for the PNG: the latencies and the held force (decimated to 1 in 5)
        "latency_ms": a.tolist(), "held_t": stamp[held][::5].tolist(), "held_force": h[::5].tolist(),
    }


def run_case(renderer: str, condition: str, duration: float, depth: float, settle: float, node_params, env, workdir,
             device_priority: str = "normal") -> dict:
    node_cmd = [sys.executable, "-m", "gfem_ros.node", "--ros-args", "--params-file", str(_config()),
                "-p", f"haptic_renderer:={renderer}", *sum((["-p", p] for p in node_params), [])]
    node_log = open(Path(workdir) / f"node-{renderer}-{condition}.log", "w")
    node = subprocess.Popen(node_cmd, env=env, stdout=node_log, stderr=subprocess.STDOUT)
    burner = None
    try:
        before = _wait_for_diagnostics(env, node, 180.0)
        if not before:
            raise RuntimeError(f"no /diagnostics from gfem_node in 180 s (log: {node_log.name})")
        if condition == "burner":
            burner = subprocess.Popen([sys.executable, "-c", _BURNER])
        elif condition != "idle":
            raise ValueError(f"condition {condition!r}; allowed: idle, burner")
        trace_path = Path(workdir) / f"trace-{renderer}-{condition}.json"
        log(f"[gfem] bench haptics: {renderer} renderer, {condition}: the device presses {1e3 * depth:g} mm for {duration:g} s")
        device = subprocess.run([sys.executable, "-m", "gfem_ros.teleop", "--ros-args", "-p", "motion:=press",
                                 "-p", f"depth:={depth}", "-p", f"duration:={duration}", "-p", "summary:=true",
                                 "-p", f"trace:={trace_path}", "-p", f"priority:={device_priority}"],
                                env=env, capture_output=True, text=True, timeout=duration + 60)
        if device.returncode != 0:
            raise RuntimeError(f"gfem_teleop failed: {device.stderr[-2000:]}")
        after = _wait_for_diagnostics(env, node, 10.0)
        others = [n for n in _nodes_on(env, int(env["ROS_DOMAIN_ID"])) if n not in ("gfem", "gfem_haptics", "bench_listener")]
        trace = json.loads(trace_path.read_text())
        device_summary = json.loads(device.stdout.strip().splitlines()[-1])
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
        node.terminate()
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
        node_log.close()
    row = {"renderer": renderer, "condition": condition, "cpu": _cpu(), "duration_s": duration, "depth_m": depth,
           "node_params": list(node_params)}
    row.update(_analyse(trace, duration, settle, press_end=1.0))
    row["device_priority"] = device_summary.get("priority")
    row["ros_domain_id"] = int(env["ROS_DOMAIN_ID"])
    row["other_nodes_on_domain"] = others  # at the end: anything here may have talked to the device
    row["poses_published"] = device_summary.get("poses_published")
    keys = ("real_time_factor", "step_ms_median", "haptic_rate_hz", "haptic_deadline_misses", "pose_to_wrench_ms_median",
            "pose_to_wrench_ms_p99", "poses_received", "haptic_priority")
    row["node"] = {k: _number(after.get(k)) for k in keys if k in after}
    row["meets"] = {k: (row.get(k) is not None and (row[k] >= v if k == "wrench_rate_hz" else row[k] <= v))
                    for k, v in TARGETS.items()}
    return row


def _number(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return value


def _config() -> Path:
    return Path(__file__).resolve().parents[2] / "config" / "gfem.yaml"


def bench_haptics(renderers, conditions, duration: float = 8.0, depth: float = 0.003, settle: float = 1.0,
                  node_params=(), domain_id: int | None = None, device_priority: str = "normal") -> list[dict]:
    env = dict(os.environ)
    # A domain of its own, localhost only: the bench must not talk to devices on the network.
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else _free_domain(env))
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    rows = []
    with tempfile.TemporaryDirectory(prefix="gfem-bench-haptics-") as workdir:
        for renderer in renderers:
            if renderer not in ("process", "thread"):
                raise ValueError(f"renderer {renderer!r}; allowed: process, thread")
            for condition in conditions:
                rows.append(run_case(renderer, condition, duration, depth, settle, node_params, env, workdir, device_priority))
                r = rows[-1]
                log(f"[gfem]   {r.get('wrench_rate_hz', 0):.0f} wrenches/s, latency {r.get('latency_ms_median', float('nan')):.2f} / "
                    f"{r.get('latency_ms_p99', float('nan')):.2f} / {r.get('latency_ms_max', float('nan')):.1f} ms, "
                    f"held {r.get('held_force_n', float('nan')):.3f} N jitter {100 * (r.get('held_jitter') or float('nan')):.1f} %")
    return rows


def markdown_table(rows) -> str:
    head = ("| renderer | condition | wrenches/s | latency median / p99 / max [ms] | held force [N] | jitter max / rms / tick / hf | "
            "non-finite | node RTF | node step [ms] |\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        n = r.get("node", {})
        lines.append(f"| {r['renderer']} | {r['condition']} | {r.get('wrench_rate_hz', 0):.0f} | "
                     f"{r.get('latency_ms_median', float('nan')):.2f} / {r.get('latency_ms_p99', float('nan')):.2f} / "
                     f"{r.get('latency_ms_max', float('nan')):.1f} | {r.get('held_force_n', float('nan')):.3f} | "
                     f"{100 * (r.get('held_jitter') or float('nan')):.1f} / {100 * (r.get('held_jitter_rms') or float('nan')):.2f} / "
                     f"{100 * (r.get('held_tick_change') or float('nan')):.2f} / {100 * (r.get('held_jitter_hf') or float('nan')):.2f} % | "
                     f"{r.get('non_finite_wrenches', 0)} | "
                     f"{n.get('real_time_factor', float('nan')):.2f} | {n.get('step_ms_median', float('nan')):.0f} |")
    if rows:
        lines.append(f"\n{rows[0]['cpu']}; targets: >= 950 wrenches/s, latency median <= 1.5 ms, p99 <= 5 ms, jitter <= 5 %.")
    return "\n".join(lines)


def write_png(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (lat, held) = plt.subplots(1, 2, figsize=(12, 4.2))
    for r in rows:
        label = f"{r['renderer']}, {r['condition']}"
        a = np.sort(np.array(r.get("latency_ms", [])))
        if a.size:
            lat.plot(a, 1.0 - np.arange(a.size) / a.size, lw=1.2, label=label)
        held.plot(r.get("held_t", []), r.get("held_force", []), lw=0.8, label=label)
    for x in (TARGETS["latency_ms_median"], TARGETS["latency_ms_p99"]):
        lat.axvline(x, color="grey", ls=":", lw=0.8)
    lat.set_xscale("log")
    lat.set_yscale("log")
    lat.set_xlabel("pose stamp to wrench at the device [ms]")
    lat.set_ylabel("fraction of wrenches later than")
    lat.set_title("latency (dotted: targets 1.5 ms median, 5 ms p99)", fontsize=9)
    lat.legend(fontsize=7)
    held.set_xlabel("time of the pose [s]")
    held.set_ylabel("|force| at the held pose [N]")
    held.set_title(f"held pose ({rows[0]['cpu'] if rows else ''})", fontsize=9)
    held.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_parser(bsub) -> None:
    s = bsub.add_parser("haptics", help="a 1 kHz device against the running node: wrench rate, latency, held-pose jitter")
    s.add_argument("--renderers", default="process,thread", help="haptic_renderer values to run: process, thread")
    s.add_argument("--conditions", default="idle,burner", help="idle, burner (a process spinning on CPU 0)")
    s.add_argument("--duration", type=float, default=8.0, help="[s] of the device's run (press 1 s, then hold)")
    s.add_argument("--depth", type=float, default=0.003, help="[m] the tool is pressed in")
    s.add_argument("--settle", type=float, default=1.0, help="[s] skipped at the start and after the press")
    s.add_argument("--node-param", action="append", default=[], metavar="NAME:=VALUE", help="a gfem_node parameter (repeatable)")
    s.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the run (default: one of its own)")
    s.add_argument("--device-priority", default="normal", choices=("normal", "nice", "fifo"),
                   help="the scripted device's scheduling (gfem_ros.realtime); the node's: --node-param haptic_priority:=...")
    add_output_arguments(s, png="latency distribution and held force")


def main(args) -> int:
    t0 = time.perf_counter()
    try:
        rows = bench_haptics(args.renderers.split(","), args.conditions.split(","), args.duration, args.depth, args.settle,
                             args.node_param, args.domain_id, args.device_priority)
    except ValueError as exc:
        raise GfemError(str(exc)) from None
    log(f"[gfem] bench: {time.perf_counter() - t0:.0f} s")
    if args.png:
        write_png(rows, args.png)
    slim = [{k: v for k, v in r.items() if k not in ("latency_ms", "held_t", "held_force")} for r in rows]  # the PNG's series
    return write_outputs(args, slim, markdown_table(rows))
