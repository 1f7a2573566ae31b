"""The `gfem` command line: `gfem run SCENE ...`, `gfem bench step ...`.

Progress and Warp's compile messages go to stderr; with --json, stdout carries exactly one JSON
object, so `gfem run cantilever --json | jq .tip_deflection_m` works.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time

import numpy as np

from .errors import GfemError

__all__ = ["main", "run_scene"]


def _progress(message: str) -> None:
    print(f"[gfem] {message}", file=sys.stderr, flush=True)


def run_scene(scene_name, *, steps=None, device=None, solver=None, grid=None, preset=None,
              resolution=None, static=False, dt=None, progress=True, csv_path=None) -> dict:
    """Simulate a scene headless and return the summary `gfem run --json` prints.

    csv_path: also write one row per step (time, damaged edges, probes, tool forces) there.
    """
    import warp as wp

    from .device import init, prepare_kernels
    from .metrics import scene_metrics
    from .scene import load_scene
    from .state import State

    dev = init(device)
    scene = load_scene(scene_name, resolution=resolution)
    steps = scene.steps if steps is None else steps
    dt = scene.dt if dt is None else dt
    model = scene.build_model(device=dev)
    prepare_kernels(dev)
    solver_name = solver or ("direct" if static else scene.solver.get("name", "multigrid"))
    sim = scene.make_solver(model, name=solver_name, grid=grid, preset=preset)
    state_0, state_1 = State(model), State(model)
    control = scene.make_control(model)
    result = {
        "scene": scene.name,
        "device": str(dev),
        "solver": sim.name,
        "grid": getattr(getattr(sim, "hierarchy", None), "grid", None),
        "node_count": model.node_count,
        "tet_count": model.tet_count,
        "dt": dt,
    }
    step_ms = []
    if static:
        t0 = time.perf_counter()
        info = sim.solve_static(state_0, control)
        result.update(static=True, steps=0, static_iterations=info["iterations"], static_residual=info["residual"],
                      static_converged=info["converged"], solve_ms=1e3 * (time.perf_counter() - t0))
    else:
        last_report = time.perf_counter()
        rows = []
        for k in range(steps):
            if scene.tools:
                control.set_tools(scene.tools_at((k + 1) * dt))  # backward Euler: end-of-step pose
            wp.synchronize_device(dev)
            t0 = time.perf_counter()
            sim.step(state_0, state_1, control, dt)
            wp.synchronize_device(dev)
            step_ms.append(1e3 * (time.perf_counter() - t0))
            state_0, state_1 = state_1, state_0
            if csv_path:
                rows.append(_csv_row(scene, sim, state_0, control, (k + 1) * dt))
            if progress and time.perf_counter() - last_report > 2.0:
                _progress(f"step {k + 1}/{steps}, median {np.median(step_ms):.2f} ms/step")
                last_report = time.perf_counter()
        result.update(static=False, steps=steps)
        if csv_path:
            _write_csv(csv_path, rows)
            result["csv"] = str(csv_path)
    positions = state_0.positions.numpy()
    result["finite"] = bool(np.all(np.isfinite(positions)))
    result["step_ms_median"] = float(np.median(step_ms)) if step_ms else None
    result["steps_per_s"] = 1e3 / result["step_ms_median"] if step_ms else None
    result.update(scene_metrics(scene, positions, state_0.damage.numpy()))
    if scene.tools:
        force, _, _ = sim.contact_wrench(state_0, control)
        result["tool_force_n"] = force.tolist()
    return result


def _csv_row(scene, sim, state, control, t) -> dict:
    from .metrics import probe_values

    positions = state.positions.numpy()
    row = {"time_s": t, "damaged_edges": int(np.count_nonzero(state.damage.numpy()))}
    if scene.probes:
        row.update(probe_values(scene, positions, sim.reaction_forces(state)))
    if scene.tools:
        force, _, _ = sim.contact_wrench(state, control)
        for i, f in enumerate(force):
            row.update({f"tool{i}_fx_n": f[0], f"tool{i}_fy_n": f[1], f"tool{i}_fz_n": f[2]})
    return row


def _write_csv(path, rows) -> None:
    import csv

    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["time_s"])
        writer.writeheader()
        writer.writerows(rows)


def _summary(result: dict) -> str:
    lines = [f"gfem run {result['scene']}: {result['tet_count']} tets, {result['node_count']} nodes on {result['device']}, "
             f"solver {result['solver']}{' ' + result['grid'] if result['grid'] else ''}"]
    if result["static"]:
        lines.append(f"  static equilibrium: {result['static_iterations']} Newton iterations, residual {result['static_residual']:.2e}, "
                     f"{'converged' if result['static_converged'] else 'NOT converged'}")
    else:
        lines.append(f"  {result['steps']} steps of {result['dt']} s: median {result['step_ms_median']:.2f} ms/step "
                     f"({result['steps_per_s']:.1f} steps/s)" if result["steps"] else "  0 steps")
    for key in ("tip_deflection_m", "analytic_tip_deflection_m", "volume_change", "pieces", "debris_nodes", "damaged_edges"):
        if key in result:
            lines.append(f"  {key}: {result[key]:.6g}" if isinstance(result[key], float) else f"  {key}: {result[key]}")
    if "tip_deflection_m" in result and result["static"]:
        err = result["tip_deflection_m"] / result["analytic_tip_deflection_m"] - 1.0
        lines.append(f"  tip deflection vs Euler-Bernoulli: {100 * err:+.2f} %")
    if "tip_deflection_m" in result and not result["static"]:
        lines.append("  (dynamic tip position; compare with Euler-Bernoulli using --static)")
    if not result["finite"]:
        lines.append("  DIVERGED: non-finite positions")
    return "\n".join(lines)


def _add_run(sub):
    p = sub.add_parser("run", help="simulate a scene headless and print a summary")
    p.add_argument("scene", help="built-in scene name or a scene .yaml file")
    p.add_argument("--steps", type=int, help="number of steps (default: the scene's)")
    p.add_argument("--dt", type=float, help="time step [s] (default: the scene's)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (default: cuda if available)")
    p.add_argument("--solver", choices=["multigrid", "direct", "pcg", "jacobi"])
    p.add_argument("--grid", help="Galerkin grid, coarse to fine, e.g. 50/all or 50/1000/all")
    p.add_argument("--preset", choices=["paper", "vcycle"], help="multigrid cycle preset")
    p.add_argument("--resolution", help="5k, 35k, 160k or a tet count")
    p.add_argument("--static", action="store_true", help="solve for static equilibrium instead of stepping")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--csv", help="write one row per step (time, damage, probes, tool forces) to this CSV file")


def _cmd_run(args) -> int:
    resolution = args.resolution
    if resolution is not None and resolution.isdigit():
        resolution = int(resolution)
    sink = sys.stderr if args.json else sys.stdout
    with contextlib.redirect_stdout(sink):  # Warp's compile messages must not mix with the JSON
        result = run_scene(args.scene, steps=args.steps, device=args.device, solver=args.solver, grid=args.grid,
                           preset=args.preset, resolution=resolution, static=args.static, dt=args.dt, csv_path=args.csv)
    if args.json:
        print(json.dumps(_jsonable(result)))
    else:
        print(_summary(result))
    return 0 if result["finite"] else 3


def _jsonable(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="gfem", description="Galerkin multigrid + graph-based FEM soft-tissue simulation")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    from . import bench

    bench.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        return bench.main(args)
    except GfemError as exc:
        print(f"gfem: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
