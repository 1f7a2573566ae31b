"""What friction, grasping and a second instrument cost per step: the node's step timed with and
without them, on the same scene, solver and motion.

    python -m benchmarks.instrument_cost --resolution 5k --out docs/results/instrument_cost_cpu.json
    python -m benchmarks.instrument_cost --png docs/results/instrument_cost.png \
        --from-json "CPU=docs/results/instrument_cost_cpu.json" "H200=docs/results/instrument_cost_35k_h200.json"

Configurations (block scene, the node's default solver: the scene's, preset accurate, dt 20 ms,
a fresh local contact model every step, as the node runs):
  sphere mu 0        the `drag` motion (5 mm sphere 3 mm in, sliding): the one-tool baseline
  sphere mu 0.3      the same with friction
  grasper mu 0       gfem_sim.motions.two_arm's grasper (two capsule jaws pinching the top face,
                     then retracting it), frictionless jaws: the same contacts without friction
  grasper mu 0.8     the same, holding the fold by friction
  grasper + blade    both arms of two_arm: a second instrument in the same step
Each row: the median step time [ms] (step plus local contact models; wall clock), the local
models' share (wall clock), the median CPU time of the process per step [ms] (what the step
costs: on a shared machine the wall time also holds the waits for a core) and the ratios to the
baseline measured in the same run. The configurations run `--rounds` times, interleaved, and
each keeps its least disturbed round (the smallest median CPU time).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import time

import numpy as np

import gfem_sim
from gfem_sim import motions
from gfem_sim.instruments import Instrument
from gfem_sim.simulation import device_tool, Simulation


def _instruments(scene, config):
    sphere = device_tool(scene, "sphere", 0.005)
    jaw = replace(device_tool(scene, "capsule", 0.002), position=np.array([0.0, 0.0, 0.03]))
    blade = replace(device_tool(scene, "blade", 0.0005), position=np.array([0.0, 0.0, 0.03]))
    if config.startswith("sphere"):
        mu = float(config.split()[-1])
        return [Instrument("tool", "sphere", replace(sphere, friction=mu))]
    grasper = Instrument("grasper", "grasper", replace(jaw, friction=0.0 if config == "grasper mu 0" else 0.8),
                         jaw_length=0.02, max_jaw_angle=1.0)
    if config == "grasper + blade":
        return [grasper, Instrument("blade", "blade", replace(blade, friction=0.0))]
    return [grasper]


def run(scene, device, config, steps, dt):
    sim = Simulation(scene, device, instruments=_instruments(scene, config), dt=dt)
    step_ms, local_ms, cpu_ms = [], [], []
    for k in range(steps):
        t = (k + 1) * dt
        if config.startswith("sphere"):
            sim.set_tool_pose(motions.position("drag", t, period=1.0), [0.0, 0.0, 0.0, 1.0])
        else:
            arms = motions.two_arm(t, period=0.5)
            p, q, jaw = arms["grasper"]
            sim.set_tool_pose(p, q, "grasper")
            sim.set_jaw(jaw, "grasper")
            if "blade" in sim.instruments:
                sim.set_tool_pose(*arms["blade"], "blade")
        t0, c0 = time.perf_counter(), time.process_time()
        report = sim.step()
        step_ms.append(1e3 * (time.perf_counter() - t0))
        cpu_ms.append(1e3 * (time.process_time() - c0))
        local_ms.append(report.local_model_ms)
    warm = slice(steps // 5, None)  # past the first steps (allocations, first contact)
    force = max(float(np.linalg.norm(s.force)) for s in report.instruments.values())
    return {"config": config, "step_ms_median": float(np.median(step_ms[warm])), "local_model_ms_median": float(np.median(local_ms[warm])),
            "step_cpu_ms_median": float(np.median(cpu_ms[warm])), "last_force_n": force, "rollbacks": sim.rollbacks}


CONFIGS = ("sphere mu 0", "sphere mu 0.3", "grasper mu 0", "grasper mu 0.8", "grasper + blade")


def write_png(results, path) -> None:
    """One bar chart per result (CPU, GPU): each configuration's step, its local models' share
    hatched, the ratio to the one-tool baseline above the bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 3.6), squeeze=False)
    for ax, (title, result) in zip(axes[0], results):
        rows = result["rows"]
        # A shared CPU: the process's CPU time is the cost (a wait for a core is not); on a GPU
        # the host threads spin while they wait, so the wall clock is.
        cpu = not result["device"].startswith("cuda")
        key = "step_cpu_ms_median" if cpu else "step_ms_median"
        x = np.arange(len(rows))
        steps = [r[key] for r in rows]
        ax.bar(x, steps, color="tab:blue", label="step, " + ("CPU time" if cpu else "wall clock"))
        if not cpu:
            ax.bar(x, [r["local_model_ms_median"] for r in rows], color="none", edgecolor="white", hatch="//",
                   label="of it, local models")
        for xi, r, h in zip(x, rows, steps):
            ax.text(xi, h, f"x{h / steps[0]:.2f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(x, [r["config"] for r in rows], rotation=25, ha="right", fontsize=8)
        ax.set_ylim(0, 1.3 * max(steps))  # room for the legend above the bars
        ax.set_ylabel("ms per step")
        ax.set_title(f"{title}: block {result['tets']} tets", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="5k")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    ap.add_argument("--png", default=None, help="draw the rows (and those of --from-json) as bars here")
    ap.add_argument("--from-json", nargs="+", metavar="TITLE=JSON", default=None,
                    help="draw earlier results instead of measuring (e.g. 'CPU=docs/results/instrument_cost_cpu.json')")
    args = ap.parse_args(argv)
    if args.from_json:
        results = []
        for item in args.from_json:
            title, _, path = item.partition("=")
            with open(path) as fh:
                results.append((title, json.load(fh)))
        write_png(results, args.png or "instrument_cost.png")
        return 0
    device = gfem_sim.init(args.device)
    scene = gfem_sim.load_scene("block", resolution=args.resolution)
    best = {}
    for _ in range(args.rounds):
        for c in CONFIGS:
            r = run(scene, device, c, args.steps, args.dt)
            if c not in best or r["step_cpu_ms_median"] < best[c]["step_cpu_ms_median"]:
                best[c] = r
    rows = [best[c] for c in CONFIGS]
    base, base_cpu = rows[0]["step_ms_median"], rows[0]["step_cpu_ms_median"]
    for r in rows:
        r["ratio_to_sphere_mu0"] = r["step_ms_median"] / base
        r["cpu_ratio_to_sphere_mu0"] = r["step_cpu_ms_median"] / base_cpu
        print(f"{r['config']:18s} step {r['step_ms_median']:8.1f} ms wall (local models {r['local_model_ms_median']:6.1f} ms), "
              f"{r['step_cpu_ms_median']:8.1f} ms CPU  x{r['cpu_ratio_to_sphere_mu0']:.2f}  |F| {r['last_force_n']:.3f} N  "
              f"rollbacks {r['rollbacks']}")
    result = {"device": str(device), "scene": "block", "resolution": args.resolution, "tets": scene.mesh.tet_count,
              "dt": args.dt, "steps": args.steps, "rounds": args.rounds, "rows": rows}
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=1)
    if args.png:
        write_png([(str(device), result)], args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
