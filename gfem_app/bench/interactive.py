"""`gfem bench interactive`: the node's step as a user drives it: a tool in contact, the haptic
local model, cuts and cracks, timed step by step.

    gfem bench interactive --scenarios palpate,cut,tear --resolution 35k --device cuda --out i.json --png i.png

Each scenario drives a `Simulation` built as `gfem_node` builds it (node defaults: the scene's
solver, contact ramp 0.5 h, the local contact model refreshed every step) with a scripted
device (`gfem_sim.motions`, pure functions of time), at the node's dt:

    palpate  block: a 5 mm sphere 3 mm into the top face and out (2 s)
    cut      block: the sphere slides across the top; the line it traced is cut at 1.0 and 1.5 s
    tear     steak: the clamped slab pressed and pulled apart until it cracks (stress fracture)

Per step: the step's wall time (`StepReport.step_ms`: the solve, the divergence check, the wrench,
the local model, the cuts and the visual surface, as the node's simulation thread spends it; the
device is synchronised by the wrench's read-back), the local model's share, and whether the
topology changed. Pose-to-wrench latency: the pose is set, the step runs, and the step's local
contact model carries the wrench for that pose, so it is the step time plus the wait for the
next step (at most dt); the local model's age when the next one replaces it is max(dt, step time).
Summary per scenario: median / p99 / max step, steps over 2x the median, the steps that changed
the topology (their max), latency median / p99 and the local model's age. JSON rows, a PNG
timeline (step time against time, topology changes marked).

Accuracy (unless `reference=False`): the same scenario again with the converged solve
(`trajectory.CONFIGS["mg_pcg_converged"]`: Newton and MG-PCG to 1e-10), and the step wrench's
deviation from it, |F_k - F_ref,k|, as a fraction of the largest reference force: max and
median over the steps. Cuts are applied at the same times; a crack may grow a step apart in
the two runs, which the max then shows.
"""

from __future__ import annotations

import numpy as np

from gfem_app.bench.common import add_output_arguments, compute_quietly, device_name, log, write_outputs
from gfem_sim import motions
import gfem_sim
from gfem_sim.kernels import prepare_kernels
from gfem_sim.scene.solver_options import OPTIONS
from gfem_sim.simulation import Simulation, device_tool
from gfem_sim.trajectory import CONFIGS

__all__ = ["SCENARIOS", "add_parser", "bench_interactive", "main", "markdown_table", "write_png"]

SCENARIOS = {
    # name: (scene, motion, duration [s], cut times [s])
    "palpate": ("block", "palpate", 2.0, ()),
    "cut": ("block", "cut", 2.0, (1.0, 1.5)),
    "tear": ("steak", "tear", 2.0, ()),
}


def _contact(scene) -> np.ndarray:
    """Where the scripted device touches: the middle of the scene's top face (as `gfem demo`)."""
    lo, hi = scene.mesh.bounds
    return np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]])


def run_scenario(name: str, resolution, device, dt: float = 0.02, warmup: int = 3, solver_overrides: dict | None = None,
                 duration: float | None = None, graph: bool = True) -> dict:
    """One scenario (for `duration` [s], None: the scenario's own); see the module docstring.
    graph False launches the step kernel by kernel (Solver.use_graph), for comparison."""
    scene_name, motion, full, cut_times = SCENARIOS[name]
    duration = full if duration is None else float(duration)
    scene = gfem_sim.load_scene(scene_name, resolution=resolution)
    overrides = {k: v for k, v in (solver_overrides or {}).items() if v is not None}
    sim = Simulation(scene, device, tool=device_tool(scene, "sphere", 0.005, 0.5), solver_overrides=overrides, dt=dt)
    sim.solver.use_graph = sim.solver.use_graph and graph
    contact = _contact(scene)
    pending = sorted(cut_times)
    rows = []
    for k in range(warmup + int(round(duration / dt))):
        t = max(k + 1 - warmup, 0) * dt
        sim.set_tool_pose(motions.position(motion, t, contact=contact), [0.0, 0.0, 0.0, 1.0])
        if k >= warmup and pending and t >= pending[0]:
            pending.pop(0)
            sim.cut(motions.cut_polyline(t, contact=contact))
        report = sim.step()
        if k < warmup:  # graph capture, first loads
            continue
        rows.append({"t": t, "step_ms": report.step_ms, "local_model_ms": report.local_model_ms,
                     "topology_changed": bool(report.topology_changed), "damaged_edges": int(report.damaged_edges),
                     "force_n": float(np.linalg.norm(report.force)), "force": [float(v) for v in report.force],
                     "rolled_back": bool(report.rolled_back)})
    steps = np.array([r["step_ms"] for r in rows])
    median = float(np.median(steps))
    latency = steps + 0.5 * 1e3 * dt  # the pose waits half a period on average for the next step
    changed = [r["step_ms"] for r in rows if r["topology_changed"]]
    solver = sim.solver
    return {
        "scenario": name, "scene": scene_name, "resolution": str(resolution), "tet_count": sim.model.tet_count,
        "device": device_name(device), "dt": dt, "solver": solver.name,
        "preset": overrides.get("preset") or scene.solver.get("preset") or OPTIONS["preset"].default,
        "tolerance": overrides.get("tolerance"), "newton_iterations_last": getattr(solver, "last_newton_iterations", None),
        "graph": bool(getattr(solver, "use_graph", False)),
        "steps": len(rows), "step_ms_median": median, "step_ms_p99": float(np.percentile(steps, 99)),
        "step_ms_max": float(steps.max()), "steps_over_2x_median": int((steps > 2.0 * median).sum()),
        "topology_changes": len(changed), "topology_change_step_ms_max": max(changed) if changed else None,
        "local_model_ms_median": float(np.median([r["local_model_ms"] for r in rows])),
        "latency_ms_median": float(np.median(latency)), "latency_ms_p99": float(np.percentile(latency, 99)),
        "local_model_age_ms_median": float(np.median(np.maximum(steps, 1e3 * dt))),
        "rollbacks": sum(r["rolled_back"] for r in rows), "damaged_edges_end": rows[-1]["damaged_edges"] if rows else 0,
        "timeline": rows,
    }


#: The converged solve the wrench is compared with (the scene's solver block minus its name).
REFERENCE = {k: v for k, v in CONFIGS["mg_pcg_converged"].solver.items() if k != "name"}


def force_errors(rows, reference_rows) -> dict:
    """The step wrench's deviation from the reference run's, relative to its largest force."""
    f = np.array([r["force"] for r in rows])
    g = np.array([r["force"] for r in reference_rows])
    scale = float(np.linalg.norm(g, axis=1).max())
    if not scale > 0.0:  # no contact in the reference run (the cut scenario's sphere only skims)
        return {"force_error_max": None, "force_error_median": None, "reference_force_max_n": scale}
    dev = np.linalg.norm(f - g, axis=1) / scale
    return {"force_error_max": float(dev.max()), "force_error_median": float(np.median(dev)),
            "reference_force_max_n": scale}


def bench_interactive(scenarios=tuple(SCENARIOS), resolution="5k", device=None, dt: float = 0.02, warmup: int = 3,
                      solver_overrides: dict | None = None, reference: bool = True, log=log) -> list[dict]:
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown:
        raise gfem_sim.GfemError(f"scenarios {unknown} unknown; allowed: {', '.join(SCENARIOS)}")
    dev = gfem_sim.init(device)
    prepare_kernels(dev)
    results = []
    for name in scenarios:
        log(f"interactive {name} at {resolution}")
        r = run_scenario(name, resolution, dev, dt, warmup, solver_overrides)
        if reference:
            ref = run_scenario(name, resolution, dev, dt, warmup, REFERENCE)
            r.update(force_errors(r["timeline"], ref["timeline"]), reference_step_ms_median=ref["step_ms_median"])
            if r["force_error_max"] is not None:
                log(f"  force error against the converged solve: max {r['force_error_max']:.2e}, "
                    f"median {r['force_error_median']:.2e} of {r['reference_force_max_n']:.3g} N")
        log(f"  {r['tet_count']} tets: step median {r['step_ms_median']:.1f} ms, p99 {r['step_ms_p99']:.1f}, "
            f"max {r['step_ms_max']:.1f}, {r['steps_over_2x_median']} steps over 2x median, "
            f"{r['topology_changes']} topology changes")
        results.append(r)
    return results


def markdown_table(rows) -> str:
    lines = ["| scenario | tets | device | step median [ms] | p99 | max | > 2x median | topology changes (max ms) | local model [ms] | latency median / p99 [ms] | force error max / median |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        change = f"{r['topology_changes']} ({r['topology_change_step_ms_max']:.1f})" if r["topology_changes"] else "0"
        accuracy = f"{r['force_error_max']:.1e} / {r['force_error_median']:.1e}" if r.get("force_error_max") is not None else "-"
        lines.append(f"| {r['scenario']} | {r['tet_count']} | {r['device']} | {r['step_ms_median']:.1f} | {r['step_ms_p99']:.1f} | "
                     f"{r['step_ms_max']:.1f} | {r['steps_over_2x_median']} | {change} | {r['local_model_ms_median']:.1f} | "
                     f"{r['latency_ms_median']:.1f} / {r['latency_ms_p99']:.1f} | {accuracy} |")
    return "\n".join(lines) + "\n"


def write_png(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 2.6 * len(rows)), squeeze=False)
    for ax, r in zip(axes[:, 0], rows):
        t = [s["t"] for s in r["timeline"]]
        ax.plot(t, [s["step_ms"] for s in r["timeline"]], lw=1.2, label="step")
        ax.plot(t, [s["local_model_ms"] for s in r["timeline"]], lw=0.8, label="local model")
        for s in r["timeline"]:
            if s["topology_changed"]:
                ax.axvline(s["t"], color="tab:red", lw=0.6, alpha=0.6)
        ax.axhline(2 * r["step_ms_median"], color="grey", ls=":", lw=0.8, label="2x median")
        ax.set_ylabel("ms")
        ax.set_title(f"{r['scenario']}: {r['scene']} {r['tet_count']} tets, {r['device']} (red: topology changed)", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_parser(bsub) -> None:
    s = bsub.add_parser("interactive", help="the node's step with a tool in contact, the local model, cuts and cracks")
    s.add_argument("--scenarios", default=",".join(SCENARIOS))
    s.add_argument("--resolution", default="5k")
    s.add_argument("--device", default=None)
    s.add_argument("--dt", type=float, default=0.02, help="[s] the node's step (gfem demo: 50 Hz)")
    s.add_argument("--preset", default=None, help="multigrid preset (default: the scene's)")
    s.add_argument("--tolerance", type=float, default=None)
    s.add_argument("--png", help="write the step-time timeline here")
    s.add_argument("--no-reference", action="store_true", help="skip the converged run the wrench is compared with")
    add_output_arguments(s)


def main(args) -> int:
    overrides = {"preset": args.preset, "tolerance": args.tolerance}
    rows = compute_quietly(lambda: bench_interactive(args.scenarios.split(","), args.resolution, args.device, args.dt,
                                                     solver_overrides=overrides, reference=not args.no_reference, log=log))
    if args.png:
        write_png(rows, args.png)
    return write_outputs(args, rows, markdown_table(rows))
