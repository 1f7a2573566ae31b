"""`gfem bench step`: step time of the Galerkin multigrid, with the accuracy it buys.

For each (scene, resolution, grid): the median time of a step (after warm-up; on `cuda` the
step is a replayed CUDA graph), the volume change after the run, and the error of one step
against the converged reference from the same state: Newton to convergence with a sparse direct
solve (or, above `--direct-max-dof` unknowns, with PCG to a relative residual of 1e-10, which is
as converged but fits the time budget; the JSON says which). Results go to JSON (and a markdown
table with --markdown).
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from gfem_app.bench.common import device_name
from gfem_sim.device import init
from gfem_sim.kernels import prepare_kernels
from gfem_sim.linalg.linear_solvers import PCGSolver
from gfem_sim.metrics import volume_change
from gfem_sim.scene.scene import load_scene
from gfem_sim.solvers.implicit import SolverDirect, SolverImplicit
from gfem_sim.state import Control, State


PAPER_TABLE_1 = {  # RTX 2060, paper Table 1 (frames per second)
    ("hanging_sphere", 34_900, "50/all"): 118.7,
    ("armadillo", 160_000, "50/1000/all"): 34.9,
}



def _one_step_error(scene, model, solver, state, dt, direct_max_dof):
    """Relative position error of one step of `solver` against the converged reference step."""
    control = Control(model)
    if 3 * model.node_count <= direct_max_dof:
        ref, ref_name = SolverDirect(model), "newton+direct"
    else:
        ref = SolverImplicit(model, PCGSolver(model, maxiter=20_000, tol=1e-10), newton_iterations=50, newton_tol=1e-10, line_search=True)
        ref_name = "newton+pcg(1e-10)"
    out_ref, out = State(model), State(model)
    ref.step(state, out_ref, control, dt)
    solver.step(state, out, control, dt)
    x0 = state.positions.numpy()
    d_ref = out_ref.positions.numpy() - x0
    d = out.positions.numpy() - x0
    return float(np.linalg.norm(d - d_ref) / max(np.linalg.norm(d_ref), 1e-300)), ref_name


def bench_step(scene_name="hanging_sphere", resolutions=("35k", "160k"), grids=("50/all", "50/1000/all"), preset="paper",
               device=None, steps=100, warmup=5, direct_max_dof=30_000, log=print, max_reference_dof=10**9):
    dev = init(device)
    prepare_kernels(dev)
    rows = []
    for res in resolutions:
        scene = load_scene(scene_name, resolution=res)
        model = scene.build_model(device=dev)
        for grid in grids:
            t0 = time.perf_counter()
            solver = scene.make_solver(model, name="multigrid", grid=grid, preset=preset)
            setup_s = time.perf_counter() - t0
            times, s0 = _time_steps(solver, scene, model, State(model), Control(model), steps, warmup, dev)
            positions = s0.positions.numpy()
            if 3 * model.node_count <= max_reference_dof:
                err, ref_name = _one_step_error(scene, model, solver, s0, scene.dt, direct_max_dof)
            else:
                err, ref_name = float("nan"), "not run"
            median_ms = float(np.median(times))
            row = {
                "scene": scene.name,
                "resolution": res,
                "tet_count": model.tet_count,
                "node_count": model.node_count,
                "grid": grid,
                "preset": preset,
                "device": device_name(dev),
                "steps": steps,
                "step_ms_median": median_ms,
                "step_ms_p90": float(np.percentile(times, 90)),
                "steps_per_s": 1e3 / median_ms,
                "graph": bool(solver.use_graph),
                "hierarchy_setup_s": setup_s,
                "volume_change": volume_change(scene.mesh, positions),
                "simulated_s": steps * scene.dt + warmup * scene.dt,
                "step_error_vs_converged": err,
                "reference": ref_name,
                "finite": bool(np.all(np.isfinite(positions))),
            }
            rows.append(row)
            log(f"[gfem] {scene.name} {model.tet_count} tets {grid}: {median_ms:.3f} ms/step ({row['steps_per_s']:.0f}/s), "
                f"volume change {100 * row['volume_change']:+.2f} %, step error {err:.2e} vs {ref_name}")
    return rows


def _time_steps(solver, scene, model, state, control, steps, warmup, dev):
    """Step times [ms] after `warmup` untimed steps, and the final state (a copy of `state` moved)."""
    a, b = State(model), State(model)
    a.assign(state)
    times = []
    for k in range(warmup + steps):
        wp.synchronize_device(dev)
        t = time.perf_counter()
        solver.step(a, b, control, scene.dt)
        wp.synchronize_device(dev)
        if k >= warmup:
            times.append(1e3 * (time.perf_counter() - t))
        a, b = b, a
    return times, a




def markdown_table(rows) -> str:
    lines = ["| scene | tets | grid | device | ms/step (median) | steps/s | volume change | one-step error vs converged | paper (RTX 2060) fps |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = next((v for (s, n, g), v in PAPER_TABLE_1.items() if s == r["scene"] and g == r["grid"] and abs(n - r["tet_count"]) < 0.3 * n), None)
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['device']} | {r['step_ms_median']:.3f} | "
                     f"{r['steps_per_s']:.0f} | {100 * r['volume_change']:+.2f} % | {r['step_error_vs_converged']:.2e} ({r['reference']}) | "
                     f"{paper if paper is not None else '-'} |")
    return "\n".join(lines)
