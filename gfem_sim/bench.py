"""`gfem bench step`: step time of the Galerkin multigrid, with the accuracy it buys.

For each (scene, resolution, grid): the median time of a step (after warm-up; on `cuda` the
step is a replayed CUDA graph), the volume change after the run, and the error of one step
against the converged reference from the same state: Newton to convergence with a sparse direct
solve (or, above `--direct-max-dof` unknowns, with PCG to a relative residual of 1e-10, which is
as converged but fits the time budget; the JSON says which). Results go to JSON (and a markdown
table with --markdown).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["add_parser", "bench_step", "main"]

PAPER_TABLE_1 = {  # RTX 2060, paper Table 1 (frames per second)
    ("hanging_sphere", 34_900, "50/all"): 118.7,
    ("armadillo", 160_000, "50/1000/all"): 34.9,
}


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON / markdown)")
    bsub = p.add_subparsers(dest="bench", required=True)
    w = bsub.add_parser("wrench", help="pose-in to wrench-out latency and rate of the haptic path")
    w.add_argument("--resolution", default="35k")
    w.add_argument("--grid", default="50/all")
    w.add_argument("--preset", default="paper")
    w.add_argument("--device", default=None)
    w.add_argument("--steps", type=int, default=50)
    w.add_argument("--warmup", type=int, default=5)
    w.add_argument("--direct-every", type=int, default=10,
                   help="every N steps in contact also time the direct (host LU) and cold-started local model and compare; 0: never")
    add_output_arguments(w)
    f = bsub.add_parser("fracture", help="step time with fracture off / on with 0, 10, 1000 damaged edges")
    f.add_argument("--cases", default="charpy@28k:50/all,steak@186k:50/1000/all",
                   help="scene@resolution:grid, comma separated")
    f.add_argument("--preset", default="paper")
    f.add_argument("--device", default=None)
    f.add_argument("--steps", type=int, default=50)
    f.add_argument("--warmup", type=int, default=5)
    add_output_arguments(f)
    s = bsub.add_parser("step", help="step time and per-step accuracy of the Galerkin multigrid")
    s.add_argument("--scene", default="hanging_sphere")
    s.add_argument("--resolutions", default="35k,160k")
    s.add_argument("--grids", default="50/all,50/1000/all")
    s.add_argument("--preset", default="paper")
    s.add_argument("--device", default=None)
    s.add_argument("--steps", type=int, default=100)
    s.add_argument("--warmup", type=int, default=5)
    s.add_argument("--direct-max-dof", type=int, default=30_000)
    s.add_argument("--max-reference-dof", type=int, default=10**9, help="skip the converged reference above this size")
    add_output_arguments(s)
    from .bench_stability import add_parser as add_stability_parser

    add_stability_parser(bsub)
    from .bench_tradeoff import add_parser as add_tradeoff_parser

    add_tradeoff_parser(bsub)


def _device_name(dev) -> str:
    """The card's name, or the CPU's model and core count (timings on a CPU are only comparable
    on the same machine)."""
    if dev.is_cuda:
        return dev.name
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    return f"cpu ({model or platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def write_csv(rows, path) -> None:
    """Rows (dicts) as CSV, one column per key any row has, in first-seen order."""
    import csv

    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)


def log(message: str) -> None:
    """Progress for the benches: stderr, so that stdout stays the table or the JSON."""
    print(message, file=sys.stderr, flush=True)


def add_output_arguments(parser, csv: bool = False, png: str | None = None) -> None:
    """The output options `write_outputs` honours (png: what the PNG shows, None for none)."""
    parser.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    parser.add_argument("--out", help="write the results as JSON here")
    if csv:
        parser.add_argument("--csv", help="write the rows as CSV here")
    if png:
        parser.add_argument("--png", help=f"write the {png} as a PNG here")
    parser.add_argument("--markdown", help="write the markdown table here")


def compute_quietly(compute):
    """`compute()` with stdout sent to stderr (Warp's messages must not mix with --json), a
    ValueError (bad arguments) raised as GfemError, and its wall time logged."""
    import contextlib

    from .errors import GfemError

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(sys.stderr):
        try:
            result = compute()
        except ValueError as exc:
            raise GfemError(str(exc)) from None
    log(f"[gfem] bench: {time.perf_counter() - t0:.0f} s")
    return result


def write_outputs(args, result, table: str, png=None, csv: bool = True) -> int:
    """What every bench writes: --out JSON, --csv (if `csv`), --png through `png(result, path)`,
    --markdown; then the table (or with --json the result) on stdout."""
    if getattr(args, "out", None):
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    if getattr(args, "csv", None) and csv:
        write_csv(result, args.csv)
    if getattr(args, "png", None) and png is not None:
        png(result, args.png)
    if getattr(args, "markdown", None):
        Path(args.markdown).write_text(table + "\n")
    print(json.dumps(result, indent=2) if args.json else table)
    return 0


def _one_step_error(scene, model, solver, state, dt, direct_max_dof):
    """Relative position error of one step of `solver` against the converged reference step."""
    from .solver import SolverDirect, SolverImplicit
    from .linear_solvers import PCGSolver
    from .state import Control, State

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
    from .device import init, prepare_kernels
    from .metrics import volume_change
    from .scene import load_scene
    from .state import Control, State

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
                "device": _device_name(dev),
                "steps": steps,
                "step_ms_median": median_ms,
                "step_ms_p90": float(np.percentile(times, 90)),
                "steps_per_s": 1e3 / median_ms,
                "cuda_graph": bool(solver.use_cuda_graph),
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
    import warp as wp

    from .state import State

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


def bench_fracture(cases, preset="paper", device=None, steps=50, warmup=5, log=print):
    """Fracture off vs on, and on with 0 / 10 / 1000 damaged edges: the pass must cost the same."""
    from dataclasses import replace

    from .device import init, prepare_kernels
    from .model import build_model
    from .scene import load_scene
    from .state import State

    dev = init(device)
    prepare_kernels(dev)
    rows = []
    for case in cases:
        name, rest = case.split("@")
        res, grid = rest.split(":")
        scene = load_scene(name, resolution=int(res) if res.isdigit() else res)
        rng = np.random.default_rng(0)
        for label, damaged in (("fracture off", None), ("0 damaged", 0), ("10 damaged", 10), ("1000 damaged", 1000)):
            material = scene.material if damaged is not None else replace(scene.material, tensile_strength=None)
            model = build_model(scene.mesh, material, scene.constrained, scene.gravity, device=dev, fracture_radius=scene.fracture_radius)
            solver = scene.make_solver(model, name="multigrid", grid=grid, preset=preset)
            control = scene.make_control(model)
            state = State(model)
            if damaged:
                d = np.zeros(model.edge_count, np.int32)
                d[rng.choice(model.edge_count, size=damaged, replace=False)] = 1
                state.damage.assign(d)
            rebuild_ms = None
            if damaged:
                t = time.perf_counter()
                solver._follow_damage(state)  # what a step pays when new edges broke
                rebuild_ms = 1e3 * (time.perf_counter() - t)
            times, final = _time_steps(solver, scene, model, state, control, steps, warmup, dev)
            ms = float(np.median(times))
            row = {"handle_rebuild_ms": rebuild_ms, "scene": scene.name, "tet_count": model.tet_count, "grid": grid, "preset": preset, "case": label,
                   "device": _device_name(dev), "step_ms_median": ms, "steps_per_s": 1e3 / ms,
                   "damaged_edges_end": int(np.count_nonzero(final.damage.numpy())),
                   "handle_rebuilds": getattr(solver, "handle_rebuilds", 0), "cuda_graph": bool(solver.use_cuda_graph)}
            rows.append(row)
            log(f"[gfem] {scene.name} {model.tet_count} tets {grid} {label}: {ms:.3f} ms/step ({1e3 / ms:.0f}/s)"
                + (f", handle rebuild {rebuild_ms:.1f} ms" if rebuild_ms else ""))
    return rows


def bench_wrench(resolution="35k", grid="50/all", preset="paper", device=None, steps=50, warmup=5, log=print, direct_every=10):
    """The haptic path on the block scene: a sphere tool palpating the top face. Per step:
    latency from setting the new tool pose to the wrench being on the host (step + wrench
    readback), and the local model's cost (contact stiffness with its default method, "pcg":
    multigrid-preconditioned CG warm-started from the previous step's solutions), separately;
    plus the 1 kHz model's evaluation time (host, numpy). Every `direct_every` steps (0: never)
    a second solver on the same state times the reference ("direct", the host LU) and pcg
    started cold, and the default's stiffness is compared with the reference's."""
    from dataclasses import replace

    from .cli import indentation_tool
    from .device import init, prepare_kernels
    from .haptics import HapticModel
    from .scene import load_scene
    from .state import Control, State

    dev = init(device)
    prepare_kernels(dev)
    scene = load_scene("block", resolution=resolution)
    model = scene.build_model(dev)
    solver = scene.make_solver(model, name="multigrid", grid=grid, preset=preset)
    reference = scene.make_solver(model, name="multigrid", grid=grid, preset=preset) if direct_every else None
    tool = indentation_tool(scene, "sphere", 0.01, 0.0)
    a, b, control = State(model), State(model), Control(model)
    latency, local_ms, iterations, converged = [], [], [], []
    direct_ms, cold_ms, cold_iterations, errors = [], [], [], []
    haptic = HapticModel()
    for k in range(warmup + steps):
        depth = 0.002 * (0.5 - 0.5 * np.cos(2 * np.pi * k / 50.0))  # palpation, 0 to 2 mm
        t0 = time.perf_counter()
        control.set_tools([replace(tool, position=tool.position - np.array([0.0, 0.0, depth]))])
        solver.step(a, b, control, scene.dt)
        force, torque, _ = solver.contact_wrench(b, control)  # device -> host: waits for the step
        t1 = time.perf_counter()
        local = solver.contact_stiffness(b, control, scene.dt)
        t2 = time.perf_counter()
        info = solver.contact_stiffness_info
        haptic.update(local)
        if k >= warmup:
            latency.append(t1 - t0)
            if info["active_nodes"]:  # out of contact nothing is solved: those calls cost ~1 ms
                local_ms.append(t2 - t1)
                iterations.append(sum(info["iterations"]) + sum(info["torque_iterations"]))
                converged.append(bool(info["converged"]))
            if reference is not None and info["active_nodes"] and (k - warmup) % direct_every == 0:
                t = time.perf_counter()
                exact = reference.contact_stiffness(b, control, scene.dt, method="direct")
                direct_ms.append(time.perf_counter() - t)
                t = time.perf_counter()
                reference.contact_stiffness(b, control, scene.dt, method="pcg", warm_start=False)
                cold_ms.append(time.perf_counter() - t)
                cold_iterations.append(sum(reference.contact_stiffness_info["iterations"]))
                errors.append(float(np.linalg.norm(local.stiffness - exact.stiffness) / max(np.linalg.norm(exact.stiffness), 1e-300)))
        a, b = b, a
    t = time.perf_counter()
    for i in range(1000):
        haptic.force(local.position + np.array([0.0, 0.0, -1e-6 * i]))
    tick = (time.perf_counter() - t) / 1000

    def stat(values, f, scale=1.0):
        return scale * float(f(values)) if values else None

    row = {"scene": "block", "tet_count": model.tet_count, "grid": grid, "preset": preset, "device": _device_name(dev),
           "pose_to_wrench_ms_median": 1e3 * float(np.median(latency)), "pose_to_wrench_ms_p90": 1e3 * float(np.percentile(latency, 90)),
           "wrench_rate_hz": 1.0 / float(np.median(latency)),
           "local_model_method": solver.contact_method, "local_model_calls_in_contact": len(local_ms),
           "local_model_ms_median": stat(local_ms, np.median, 1e3), "local_model_ms_p90": stat(local_ms, lambda v: np.percentile(v, 90), 1e3),
           "local_model_iterations_median": stat(iterations, np.median), "local_model_iterations_max": stat(iterations, np.max),
           "local_model_converged_fraction": stat(converged, np.mean),
           "local_model_cold_ms_median": stat(cold_ms, np.median, 1e3), "local_model_cold_iterations_median": stat(cold_iterations, np.median),
           "local_model_direct_ms_median": stat(direct_ms, np.median, 1e3),
           "stiffness_error_vs_direct_median": stat(errors, np.median), "stiffness_error_vs_direct_max": stat(errors, np.max),
           "reference_samples": len(errors),
           "haptic_tick_us": 1e6 * tick, "cuda_graph": bool(solver.use_cuda_graph)}
    log(f"[gfem] block {model.tet_count} tets {grid}: pose->wrench {row['pose_to_wrench_ms_median']:.2f} ms "
        f"({row['wrench_rate_hz']:.0f} Hz), local model ({row['local_model_method']}) {_fmt(row['local_model_ms_median'], '.1f')} ms "
        f"({_fmt(row['local_model_iterations_median'], '.0f')} iterations; cold {_fmt(row['local_model_cold_ms_median'], '.1f')} ms, "
        f"direct {_fmt(row['local_model_direct_ms_median'], '.1f')} ms; error vs direct <= {_fmt(row['stiffness_error_vs_direct_max'], '.1e')}), "
        f"1 kHz tick {row['haptic_tick_us']:.1f} us")
    return [row]


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def wrench_markdown(rows) -> str:
    lines = ["| scene | tets | grid | device | pose->wrench ms (median / p90) | wrench rate Hz | local model ms (method, warm) | "
             "iterations (median / max) | cold pcg ms | direct ms | K error vs direct (median / max) | 1 kHz tick us |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['device']} | {r['pose_to_wrench_ms_median']:.2f} / "
                     f"{r['pose_to_wrench_ms_p90']:.2f} | {r['wrench_rate_hz']:.0f} | {_fmt(r.get('local_model_ms_median'), '.1f')} "
                     f"({r.get('local_model_method', '-')}) | {_fmt(r.get('local_model_iterations_median'), '.0f')} / "
                     f"{_fmt(r.get('local_model_iterations_max'), '.0f')} | {_fmt(r.get('local_model_cold_ms_median'), '.1f')} | "
                     f"{_fmt(r.get('local_model_direct_ms_median'), '.1f')} | {_fmt(r.get('stiffness_error_vs_direct_median'), '.1e')} / "
                     f"{_fmt(r.get('stiffness_error_vs_direct_max'), '.1e')} | {r['haptic_tick_us']:.1f} |")
    return "\n".join(lines)


def fracture_markdown(rows) -> str:
    paper = {"charpy": "152.5 fps (graph-based FEM alone: 4.7)", "steak": "24.7 fps"}
    lines = ["| scene | tets | grid | case | device | ms/step | steps/s | handle rebuild ms | paper (RTX 2060) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rebuild = f"{r['handle_rebuild_ms']:.1f}" if r.get("handle_rebuild_ms") else "-"
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['case']} | {r['device']} | {r['step_ms_median']:.3f} | "
                     f"{r['steps_per_s']:.0f} | {rebuild} | {paper.get(r['scene'], '-')} |")
    return "\n".join(lines)


def markdown_table(rows) -> str:
    lines = ["| scene | tets | grid | device | ms/step (median) | steps/s | volume change | one-step error vs converged | paper (RTX 2060) fps |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = next((v for (s, n, g), v in PAPER_TABLE_1.items() if s == r["scene"] and g == r["grid"] and abs(n - r["tet_count"]) < 0.3 * n), None)
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['device']} | {r['step_ms_median']:.3f} | "
                     f"{r['steps_per_s']:.0f} | {100 * r['volume_change']:+.2f} % | {r['step_error_vs_converged']:.2e} ({r['reference']}) | "
                     f"{paper if paper is not None else '-'} |")
    return "\n".join(lines)


def main(args) -> int:
    if args.bench == "stability":
        from .bench_stability import main as stability_main

        return stability_main(args)
    if args.bench == "tradeoff":
        from .bench_tradeoff import main as tradeoff_main

        return tradeoff_main(args)
    if args.bench == "wrench":
        rows = compute_quietly(lambda: bench_wrench(args.resolution, args.grid, args.preset, args.device, args.steps,
                                                    args.warmup, log, args.direct_every))
        return write_outputs(args, rows, wrench_markdown(rows))
    if args.bench == "fracture":
        rows = compute_quietly(lambda: bench_fracture(args.cases.split(","), args.preset, args.device, args.steps,
                                                      args.warmup, log))
        return write_outputs(args, rows, fracture_markdown(rows))
    rows = compute_quietly(lambda: bench_step(args.scene, args.resolutions.split(","), args.grids.split(","), args.preset,
                                              args.device, args.steps, args.warmup, args.direct_max_dof, log,
                                              args.max_reference_dof))
    return write_outputs(args, rows, markdown_table(rows))
