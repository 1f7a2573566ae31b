"""`gfem bench tradeoff`: time per step against accuracy, solver configurations on one scene.

Every configuration steps the same scene from the same initial state (rest) at the same dt for
the same N steps; the converged reference (Newton to convergence with a sparse direct solve and
a line search, `SolverDirect`) steps it too. Per configuration:

    time       median [ms] of one step on the device (wp.synchronize_device around solver.step;
               reading the positions back for the comparison is not timed)
    error      relative displacement error per step k against the reference,
                   e_k = max_i |x_k,i - x_ref_k,i| / max_i |x_ref_k,i - X_i|   (X: rest positions),
               reported as its maximum and its mean over the steps
    metric     the scene's own quantity at the end, and its error against the reference's:
                   hanging_sphere  volume change (V - V0) / V0; error |dV - dV_ref| (absolute)
                   cantilever      tip deflection [m]; error |d - d_ref| / |d_ref|
                   block           force on a 1 cm sphere pressed steadily into the top face
                                   (0 to `depth` over the run, gfem_sim.indentation) [N];
                                   error |F - F_ref| / |F_ref|

Configurations (`CONFIGS`): Galerkin multigrid grid setups, smoothers and sweeps, coarse
iterations, cycles and Newton iterations around the paper's setting; PCG at fixed iteration
counts; Jacobi only; explicit symplectic Euler at the same outer dt with enough substeps to be
stable (`explicit_substeps`; its time is per outer step); and the Newton physics engine's VBD
soft-body solver (`gfem_app/bench/peers/newton_vbd.py`, when the `newton` package is installed). A run
that raises or produces non-finite positions or a node faster than 50 m/s is a failure, kept in
the table and left off the chart.

The Pareto front is the set of configurations no other one beats in both time and error
(trajectory max). Output: JSON / CSV rows and a PNG (log-log time against the trajectory error
and against the metric's error, each front connected; `--from-json` redraws an earlier run).
`--table2` instead runs the paper's Table 2 experiment (volume gain of the hanging sphere).
Results and findings: docs/tradeoff.md.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
import time

import numpy as np
import warp as wp

from gfem_app.bench.common import add_output_arguments, compute_quietly, device_name, log, write_csv, write_outputs
from gfem_app.bench.peers.newton_vbd import NewtonVBDStepper, unavailable_reason
from gfem_sim import trajectory
from gfem_sim.device import init
from gfem_sim.kernels import prepare_kernels
from gfem_sim.metrics import tip_deflection, volume_change
from gfem_sim.scene.solver_options import solver_from_config
from gfem_sim.solvers.explicit import SolverExplicit
from gfem_sim.state import State
from gfem_sim.trajectory import (REFERENCE, SOLVER_FAILURES, build_scenario, Config, explicit_substeps, run_trajectory,
                                 Scenario, trajectory_errors)

__all__ = ["CONFIGS", "DEFAULT_CONFIGS", "REFERENCE", "Scenario", "add_parser", "bench_tradeoff", "build_scenario",
           "explicit_substeps", "main", "markdown_table", "pareto_front", "run_trajectory", "table2_row",
           "trajectory_errors", "write_csv", "write_png"]

CONFIGS = {
    **trajectory.CONFIGS,
    "vbd10": Config("newton VBD, 10 iterations", "newton_vbd", {"name": "newton_vbd", "iterations": 10}),
    "vbd40": Config("newton VBD, 40 iterations", "newton_vbd", {"name": "newton_vbd", "iterations": 40}),
    "vbd160": Config("newton VBD, 160 iterations", "newton_vbd", {"name": "newton_vbd", "iterations": 160}),
    # newton's own examples substep VBD (e.g. 10 substeps of 10 iterations per frame).
    "vbd10x10": Config("newton VBD, 10 substeps x 10 iterations", "newton_vbd", {"name": "newton_vbd", "iterations": 10, "substeps": 10}),
}
"""The library's configurations (gfem_sim.trajectory) plus the Newton engine's VBD peer."""

DEFAULT_CONFIGS = tuple(CONFIGS)

FAMILY_STYLE = {  # colour, marker
    "direct": ("black", "*"),
    "multigrid": ("tab:blue", "o"),
    "pcg": ("tab:orange", "s"),
    "jacobi": ("tab:green", "^"),
    "explicit": ("tab:red", "D"),
    "newton_vbd": ("tab:purple", "P"),
}

def make_stepper(config: Config, scenario: Scenario):
    """The object whose step(state_in, state_out, control, dt) the trajectory runs."""
    cfg = config.solver
    if cfg["name"] == "newton_vbd":
        contact = math.sqrt(scenario.tool.radius * scenario.depth) if scenario.tool is not None else None  # Hertz: a = sqrt(R d)
        return NewtonVBDStepper(scenario.model, iterations=cfg.get("iterations", 10), tool=scenario.tool, contact_radius=contact,
                                substeps=cfg.get("substeps", 1))
    return trajectory.make_solver(config, scenario)


def scene_metric(scenario: Scenario, meter, state, control) -> float:
    """The scenario's metric at `state`: volume change, tip deflection [m] or the tool force [N]
    (the body's push on the tool along +z: > 0 while it presses in). A peer with its own contact
    law (`contact_force`) is measured by that law."""
    x = state.positions.numpy()
    if scenario.metric == "contact_force" and hasattr(meter, "contact_force"):  # a peer's own contact law
        return meter.contact_force(x, control)
    if scenario.metric == "tip_deflection":
        return tip_deflection(scenario.scene.mesh, x)
    if scenario.metric == "contact_force":
        force, _, _ = meter.contact_wrench(state, control)
        return float(force[0][2])
    return volume_change(scenario.scene.mesh, x)


def metric_error(metric: str, value: float, reference: float) -> float:
    """Volume change: |dV - dV_ref| (already relative); others: |m - m_ref| / |m_ref|."""
    if metric == "volume_change":
        return abs(value - reference)
    return abs(value - reference) / max(abs(reference), 1e-300)


# -- the sweep ---------------------------------------------------------------------------------


def _finite_or_none(row: dict) -> dict:
    """Non-finite floats as None: the rows go to JSON, which has no NaN."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def _run_config(scenario, name, config, meter, is_reference=False):
    """One configuration's trajectory, positions and the measured row (errors filled in later)."""
    t0 = time.perf_counter()
    stepper = make_stepper(config, scenario)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run = run_trajectory(scenario, stepper)
    wall_s = time.perf_counter() - t0
    times = run["times_ms"]
    done = run["failure"] is None
    newton = getattr(stepper, "last_newton_iterations", None)
    measure = stepper if hasattr(stepper, "contact_force") else meter  # a peer measures by its own contact law
    row = {
        "config": name,
        "label": config.label,
        "family": config.family,
        "solver": json.dumps(config.solver, sort_keys=True),
        "substeps": getattr(stepper, "substeps", None),
        "passed": done,
        "failure": run["failure"],
        "steps_done": len(run["positions"]),
        "step_ms_median": float(np.median(times)) if times else None,
        "step_ms_p90": float(np.percentile(times, 90)) if times else None,
        "setup_s": setup_s,
        "wall_s": wall_s,
        "last_newton_iterations": newton,
        "last_linear_iterations": getattr(stepper, "last_linear_iterations", None),
        "is_reference": is_reference,
        "metric": scene_metric(scenario, measure, run["state"], run["control"]) if done else None,
        "mismatch": getattr(stepper, "mismatch", None),
    }
    return row, run["positions"]


def bench_tradeoff(scene_name="hanging_sphere", resolution="5k", steps=40, configs=None, device=None, dt=None,
                   depth=0.003, tool_radius=0.01, log=print, reference=REFERENCE) -> list[dict]:
    """Every configuration in `configs` (names from CONFIGS; None: DEFAULT_CONFIGS) on one
    scene; the reference (`direct`, or `mg_pcg_converged` on the device where the host LU is too
    slow) runs first. Configurations needing an unavailable package (newton) are
    skipped with a message. Returns one row each, with the Pareto front marked."""
    names = list(DEFAULT_CONFIGS if configs is None else configs)
    for name in names:
        if name not in CONFIGS:
            raise ValueError(f"unknown configuration {name!r}; allowed: {', '.join(CONFIGS)}")
    if reference not in CONFIGS:
        raise ValueError(f"unknown reference {reference!r}; allowed: {', '.join(CONFIGS)}")
    ref_name = reference
    names = [ref_name] + [n for n in names if n != ref_name]
    names = [n for n in names if _available(CONFIGS[n], log)]
    dev = init(device)
    prepare_kernels(dev)
    scenario = build_scenario(scene_name, resolution, dev, steps, dt, depth, tool_radius)
    meter = SolverExplicit(scenario.model, use_graph=False)  # evaluates the tool force for every run
    rest = scenario.model.mesh.vertices
    common = {"scene": scenario.scene.name, "resolution": str(resolution), "tet_count": scenario.model.tet_count,
              "node_count": scenario.model.node_count, "device": device_name(dev), "dt": scenario.dt, "steps": steps,
              "metric_name": scenario.metric, "tool_depth_m": scenario.depth if scenario.tool else None}
    rows, reference = [], None
    for name in names:
        row, positions = _run_config(scenario, name, CONFIGS[name], meter, name == ref_name)
        if name == ref_name:
            if not row["passed"]:
                raise RuntimeError(f"the converged reference failed ({row['failure']}): nothing to measure against")
            reference, ref_metric = positions, row["metric"]
        errors = trajectory_errors(positions, reference, rest) if row["passed"] else None
        run_scale = trajectory_errors(positions, reference, rest, "run") if row["passed"] else None
        row.update({
            "traj_error_run_scale_max": float(run_scale.max()) if run_scale is not None else None,
            "traj_error_max": float(errors.max()) if errors is not None else None,
            "traj_error_mean": float(errors.mean()) if errors is not None else None,
            "traj_error_final": float(errors[-1]) if errors is not None else None,
            "metric_reference": ref_metric,
            "metric_error": metric_error(scenario.metric, row["metric"], ref_metric) if row["passed"] else None,
        })
        rows.append(_finite_or_none({**common, **row}))
        r = rows[-1]
        log(f"[gfem] {scenario.scene.name} {name:20s} " + (
            f"{r['step_ms_median']:9.2f} ms/step  error max {r['traj_error_max']:.2e} mean {r['traj_error_mean']:.2e}  "
            f"{scenario.metric} {r['metric']:.4g} (ref {ref_metric:.4g})" if r["passed"] else f"FAILED: {r['failure']}"))
    front = set(pareto_front(rows))
    for i, r in enumerate(rows):
        r["pareto"] = i in front
    return rows


def _available(config: Config, log) -> bool:
    if config.solver["name"] != "newton_vbd":
        return True

    reason = unavailable_reason()
    if reason:
        log(f"[gfem] skipping {config.label}: {reason}")
    return reason is None


def pareto_front(rows, error: str = "traj_error_max") -> list[int]:
    """Indices of the rows no other row dominates in (step_ms_median, rows[error]): b
    dominates a when it is no worse in both and better in one. Failed rows are never on it."""
    pts = [(i, r["step_ms_median"], r[error]) for i, r in enumerate(rows)
           if r.get("passed") and r.get("step_ms_median") is not None and r.get(error) is not None]
    front = []
    for i, t, e in pts:
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for _, t2, e2 in pts):
            front.append(i)
    return front


# -- the paper's Table 2 -----------------------------------------------------------------------


PAPER_TABLE_2 = {"ours (Galerkin multigrid, paper)": 0.19, "stable Neo-Hookean (Smith et al. 2018)": 0.043}
"""Volume gain of the hanging sphere, nu ~ 0.48 (paper Table 2)."""


def table2_row(resolution="35k", steps=300, configs=("mg", "mg_heavy"), device=None, log=print, every=10) -> dict:
    """The paper's Table 2 experiment on our hanging sphere: the volume change after `steps`
    steps of the scene's dt for each configuration in `configs`, sampled every `every` steps,
    plus the converged static equilibrium of the same stable Neo-Hookean body (Newton + direct
    solve, `solve_static`), which a damped trajectory settles to. The paper states no
    trajectory length; equilibrium is where "volume gain" is unambiguous. Returns
    {"static": ..., "runs": {name: {...}}, ...} with the volume change histories [fraction]."""
    unknown = [name for name in configs if name not in CONFIGS]
    if unknown:
        raise ValueError(f"unknown configuration(s) {unknown}; allowed: {', '.join(CONFIGS)}")
    dev = init(device)
    prepare_kernels(dev)
    scenario = build_scenario("hanging_sphere", resolution, dev, steps)
    scene, model = scenario.scene, scenario.model
    out = {"scene": scene.name, "resolution": str(resolution), "tet_count": model.tet_count, "node_count": model.node_count,
           "poisson_ratio": scene.material.poisson_ratio, "material": scene.material.model, "device": device_name(dev),
           "dt": scene.dt, "steps": steps, "simulated_s": steps * scene.dt, "paper": PAPER_TABLE_2, "runs": {}}
    t0 = time.perf_counter()
    static = State(model)
    direct = solver_from_config({"name": "direct"}, model)
    info = direct.solve_static(static, scene.make_control(model))
    out["static"] = {"volume_change": volume_change(scene.mesh, static.positions.numpy()), "converged": bool(info["converged"]),
                     "iterations": info["iterations"], "tip_sag_m": _sag(scene.mesh, static.positions.numpy()),
                     "wall_s": time.perf_counter() - t0}
    log(f"[gfem] static equilibrium (Newton + direct): volume change {100 * out['static']['volume_change']:+.3f} %")
    for name in configs:
        t0 = time.perf_counter()
        solver = make_stepper(CONFIGS[name], scenario)
        run = _volume_history(scenario, solver, every)
        run.update(label=CONFIGS[name].label, wall_s=time.perf_counter() - t0)
        eq = out["static"]["volume_change"]
        run["distance_to_equilibrium"] = abs(run["volume_change"] - eq) if run["volume_change"] is not None else None
        out["runs"][name] = _finite_or_none(run)
        log(f"[gfem] {name}: volume change {100 * (run['volume_change'] or float('nan')):+.3f} % after {run['steps_done']} steps, "
            f"max {100 * (run['volume_change_max'] or float('nan')):+.3f} %, {run['wall_s']:.0f} s")
    return out


def _sag(mesh, x) -> float:
    """[m] the drop of the sphere's lowest rest point."""
    i = int(np.argmin(mesh.vertices[:, 2]))
    return float(mesh.vertices[i, 2] - x[i, 2])


def _volume_history(scenario, solver, every) -> dict:
    """Step from rest, recording the volume change every `every` steps (no positions kept: the
    run may be long). The largest node speed at the end tells whether it has settled."""
    model, mesh = scenario.model, scenario.scene.mesh
    a, b = State(model), State(model)
    control = scenario.scene.make_control(model)
    history, times, failure, k = [], [], None, 0
    with np.errstate(all="ignore"):
        for k in range(1, scenario.steps + 1):
            t = time.perf_counter()
            try:
                solver.step(a, b, control, scenario.dt)
                wp.synchronize_device(model.device)
            except SOLVER_FAILURES as exc:
                failure = f"raised {type(exc).__name__}"
                break
            times.append(1e3 * (time.perf_counter() - t))
            a, b = b, a
            if k % every == 0 or k == scenario.steps:
                x = a.positions.numpy()
                if not np.all(np.isfinite(x)):
                    failure = "non-finite"
                    break
                history.append((k * scenario.dt, volume_change(mesh, x)))
    x, v = a.numpy()
    values = [h[1] for h in history]
    return {"failure": failure, "steps_done": k if failure is None else k - 1, "simulated_s": (k if failure is None else k - 1) * scenario.dt,
            "volume_change": values[-1] if values and failure is None else None,
            "volume_change_max": max(values) if values else None, "volume_change_min": min(values) if values else None,
            "history": history, "final_max_speed_m_s": float(np.sqrt((v * v).sum(axis=1).max())),
            "final_sag_m": _sag(mesh, x), "step_ms_median": float(np.median(times)) if times else None}


# -- reporting --------------------------------------------------------------------------------


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _metric_text(r: dict) -> str:
    if r["metric"] is None:
        return "-"
    if r["metric_name"] == "volume_change":
        return f"{100 * r['metric']:+.3f} %"
    unit = "mm" if r["metric_name"] == "tip_deflection" else "N"
    value = 1e3 * r["metric"] if unit == "mm" else r["metric"]
    return f"{value:.4g} {unit}"


def _metric_error_text(r: dict) -> str:
    if r["metric_error"] is None:
        return "-"
    if r["metric_name"] == "volume_change":
        return f"{100 * r['metric_error']:.3f} pts"
    return f"{100 * r['metric_error']:.2f} %"


def markdown_table(rows) -> str:
    """One line per row, in the order run (the reference first); failed runs say how."""
    name = rows[0]["metric_name"].replace("_", " ") if rows else "metric"
    lines = [f"| configuration | ms/step (median) | traj. error max | traj. error mean | {name} | {name} error | front |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        label = r["label"] + (f" ({r['substeps']} substeps)" if r["family"] == "explicit" and r.get("substeps") else "")
        if not r["passed"]:
            lines.append(f"| {label} | {_fmt(r['step_ms_median'], '.2f')} | **failed: {r['failure']}** (step {r['steps_done'] + 1}) | - | - | - | |")
            continue
        lines.append(f"| {label} | {r['step_ms_median']:.2f} | {r['traj_error_max']:.2e} | {r['traj_error_mean']:.2e} | "
                     f"{_metric_text(r)} | {_metric_error_text(r)} | {'**yes**' if r['pareto'] else ''} |")
    return "\n".join(lines)


def write_png(rows, path) -> None:
    """Two log-log panels of time per step against (left) the trajectory error, max over steps,
    the chart's headline, and (right) the scene metric's error: one colour per family, every
    point labelled, each panel's Pareto front connected, the reference (error 0) a vertical line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(18, 7))
    r0 = rows[0] if rows else {}
    metric = (r0.get("metric_name") or "metric").replace("_", " ")
    unit = "absolute, volume fraction" if r0.get("metric_name") == "volume_change" else "relative"
    panels = [(axes[0], "traj_error_max", "trajectory error: max over steps of max|x - x_ref| / max|x_ref - X|"),
              (axes[1], "metric_error", f"{metric} error at the end vs the reference's ({unit})")]
    for ax, key, ylabel in panels:
        _panel(ax, rows, key, ylabel)
    failed = [r["label"] for r in rows if not r["passed"]]
    title = (f"{r0.get('scene')}: {r0.get('tet_count')} tets, dt = {1e3 * r0.get('dt', 0):.3g} ms, {r0.get('steps')} steps; "
             f"{r0.get('device')}")
    fig.suptitle(title + (f"\nfailed (not shown): {', '.join(failed)}" if failed else ""), fontsize=10)
    fig.tight_layout()
    for ax, key, _ in panels:  # last: labels are measured where they will be drawn
        _label_points(fig, ax, [r for r in rows if _shown(r, key)], key)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _shown(r: dict, key: str) -> bool:
    return bool(r["passed"] and not _is_reference(r) and r.get(key))


def _is_reference(r: dict) -> bool:
    return bool(r.get("is_reference", r["config"] == REFERENCE))  # rows written before the flag: `direct`


def _panel(ax, rows, key, ylabel) -> None:
    shown = [r for r in rows if _shown(r, key)]
    for family, (colour, marker) in FAMILY_STYLE.items():
        pts = [r for r in shown if r["family"] == family]
        if pts:
            ax.scatter([r["step_ms_median"] for r in pts], [r[key] for r in pts], c=colour, marker=marker,
                       s=46, label=family.replace("_", " "), zorder=3, edgecolors="white", linewidths=0.5)
    on_front = set(pareto_front(rows, key))
    front = sorted((r for i, r in enumerate(rows) if i in on_front and _shown(r, key)), key=lambda r: r["step_ms_median"])
    if front:
        ax.step([r["step_ms_median"] for r in front], [r[key] for r in front], where="post", color="0.3",
                linewidth=1.0, linestyle="--", zorder=2, label="Pareto front")
        ax.scatter([r["step_ms_median"] for r in front], [r[key] for r in front], s=130, facecolors="none",
                   edgecolors="0.2", linewidths=1.0, zorder=4)
    ref = next((r for r in rows if _is_reference(r)), None)
    if ref is not None:
        ax.axvline(ref["step_ms_median"], color="black", linewidth=1.2, linestyle=":", zorder=1,
                   label=f"converged reference (error 0): {ref['step_ms_median']:.0f} ms")
    ax.set_xscale("log")
    ax.set_yscale("log")
    lo, hi = ax.get_xlim()
    ax.set_xlim(lo, hi * 2.0)  # room for the slowest points' labels
    ax.set_xlabel("time per step [ms] (median)")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="best")


_LABEL_OFFSETS = [(5, 3), (5, -9), (-5, 3), (-5, -9), (5, 11), (5, -17), (-5, 11), (-5, -17), (5, 19), (5, -25)]
"""Label positions tried in turn [points from the marker]; negative x: the label ends there."""


def _label_points(fig, ax, rows, key: str = "traj_error_max") -> None:
    """Label every point at the first offset whose text overlaps no label placed so far (a
    greedy pass over the points from the fastest; the last offset is kept if none is free)."""
    ax.set_xlim(*ax.get_xlim())  # freeze the limits the scatter chose
    ax.set_ylim(*ax.get_ylim())
    renderer = fig.canvas.get_renderer()
    placed = []
    for r in sorted(rows, key=lambda r: r["step_ms_median"]):
        for dx, dy in _LABEL_OFFSETS:
            text = ax.annotate(r["label"], (r["step_ms_median"], r[key]), textcoords="offset points", xytext=(dx, dy),
                               fontsize=6.5, color="0.25", ha="left" if dx > 0 else "right")
            box = text.get_window_extent(renderer).expanded(1.02, 1.1)
            if not any(box.overlaps(other) for other in placed) or (dx, dy) == _LABEL_OFFSETS[-1]:
                placed.append(box)
                break
            text.remove()


def table2_markdown(result: dict) -> str:
    s = result["static"]
    lines = [f"| method ({result['tet_count']} tets) | volume change at the end | range over the run | max node speed at the end | "
             "paper (Table 2) |", "|---|---|---|---|---|"]
    pct = lambda v: _fmt(None if v is None else 100 * v, "+.3f")  # noqa: E731
    for name, run in result["runs"].items():
        paper = {"mg": "19 %", "mg_heavy": "11 % (sec. 4.1)", "direct": "4.3 % (stable Neo-Hookean)"}.get(name, "-")
        lines.append(f"| {run['label']}, {run['steps_done']} steps ({run['simulated_s']:.2f} s) | {pct(run['volume_change'])} % | "
                     f"{pct(run['volume_change_min'])} to {pct(run['volume_change_max'])} % | "
                     f"{_fmt(1e3 * run['final_max_speed_m_s'], '.2f')} mm/s | {paper} |")
    lines.append(f"| stable Neo-Hookean, converged static equilibrium (Newton + direct) | {pct(s['volume_change'])} % | - | 0 | 4.3 % |")
    return "\n".join(lines)


# -- command line -----------------------------------------------------------------------------


def add_parser(bsub) -> None:
    t = bsub.add_parser("tradeoff", help="time per step vs accuracy of solver configurations on one scene (CSV/JSON/PNG)")
    t.add_argument("--scene", default="hanging_sphere", help="hanging_sphere, cantilever, block (or another scene)")
    t.add_argument("--resolution", default="5k", help="5k, 35k, 160k or a tet count (default 5k: the sweep in minutes on a CPU)")
    t.add_argument("--steps", type=int, default=40, help="steps from rest (--table2: the run's length)")
    t.add_argument("--dt", type=float, default=None, help="[s] default: the scene's")
    t.add_argument("--configs", default=",".join(DEFAULT_CONFIGS),
                   help="comma separated (the reference, direct, always runs first), from: " + ", ".join(CONFIGS))
    t.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    t.add_argument("--reference", default=REFERENCE,
                   help="the converged solve: direct (Newton + host LU) or mg_pcg_converged (Newton + MG-PCG to 1e-10, device)")
    t.add_argument("--depth", type=float, default=0.003, help="[m] block: the tool's final depth")
    t.add_argument("--tool-radius", type=float, default=0.01, help="[m] block: the sphere's radius")
    t.add_argument("--table2", action="store_true",
                   help="instead: the paper's Table 2 (hanging sphere volume change over --steps, and the static equilibrium)")
    t.add_argument("--table2-configs", default="mg,mg_heavy", help="the configurations --table2 runs (comma separated)")
    t.add_argument("--from-json", help="instead of running: read the rows of an earlier --out (to redraw the PNG, CSV, table)")
    add_output_arguments(t, csv=True, png="chart")


def main(args) -> int:
    if args.from_json:
        result = json.loads(Path(args.from_json).read_text())
    elif args.table2:
        result = compute_quietly(lambda: table2_row(args.resolution, args.steps, args.table2_configs.split(","),
                                                    args.device, log))
    else:
        result = compute_quietly(lambda: bench_tradeoff(args.scene, args.resolution, args.steps, args.configs.split(","),
                                                        args.device, args.dt, args.depth, args.tool_radius, log,
                                                        args.reference))
    table2 = args.table2 or isinstance(result, dict)  # a Table 2 result read back
    if table2:
        return write_outputs(args, result, table2_markdown(result), csv=False)
    return write_outputs(args, result, markdown_table(result), png=write_png)
