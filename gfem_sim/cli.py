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
from .material import MATERIAL_PRESETS

__all__ = ["main", "run_scene"]


def _progress(message: str) -> None:
    print(f"[gfem] {message}", file=sys.stderr, flush=True)


def indentation_tool(scene, shape: str, radius: float, depth: float):
    """A tool above the middle of the scene's top face, `depth` [m] into it (tip below the
    surface), and its velocity (zero): the Hertz indentation set-up."""
    from .contact import Tool

    lo, hi = scene.mesh.bounds
    centre = 0.5 * (lo + hi)
    X, edges = scene.mesh.vertices, scene.mesh.edges
    top = X[:, 2].max()
    # Penalty stiffness and smoothing from the element size where the tool touches (the block is
    # graded): kappa = 100 E / h keeps the penetration about 1 % of the local strain over h.
    mid = 0.5 * (X[edges[:, 0]] + X[edges[:, 1]])
    near = np.linalg.norm(mid - np.array([centre[0], centre[1], top]), axis=1) < 2.0 * radius
    lengths = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1)
    h = float(np.median(lengths[near])) if near.any() else float(lengths.mean())
    kappa = 100.0 * scene.material.youngs_modulus / h
    # A capsule or blade lies along y (tool x axis turned 90 degrees about z).
    q = [0.0, 0.0, 0.0, 1.0] if shape == "sphere" else [0.0, 0.0, 0.7071067811865476, 0.7071067811865476]
    return Tool(shape, radius, 0.0 if shape == "sphere" else radius * 2, kappa, smoothing=0.05 * h,
                position=np.array([centre[0], centre[1], top + radius - depth]), orientation=np.array(q))


def hertz_force(scene, radius: float, depth: float) -> float:
    """F = 4/3 E* sqrt(R) d^(3/2) [N], E* = E / (1 - nu^2) (rigid sphere on an elastic half-space)."""
    e_star = scene.material.youngs_modulus / (1.0 - scene.material.poisson_ratio ** 2)
    return 4.0 / 3.0 * e_star * np.sqrt(radius) * max(depth, 0.0) ** 1.5


def run_scene(scene_name, *, steps=None, device=None, solver=None, grid=None, preset=None,
              resolution=None, static=False, dt=None, progress=True, csv_path=None,
              tool=None, tool_radius=0.005, indent=None, export_surface=None, export_tets=None, record=None,
              material=None) -> dict:
    """Simulate a scene headless and return the summary `gfem run --json` prints.

    csv_path: also write one row per step (time, damaged edges, probes, tool forces) there.
    tool, tool_radius, indent: press a tool ("sphere", "capsule", "blade") of that radius [m]
    `indent` [m] into the middle of the top face: at once with --static (reports force_n and,
    for a sphere, hertz_force_n), or descending steadily to that depth over the steps. With a
    plastic material the tool presses and comes back out (`indent_schedule`) and the summary
    reports dent_depth_m, the permanent depth of the surface point under the tool.
    material: a `MATERIAL_PRESETS` name (e.g. "ductile") replacing the scene's material.
    export_surface, export_tets: write the final watertight visual surface (.obj/.ply/.stl, via
    trimesh) and the deformed tet mesh with its damage (.vtu/.msh/..., via meshio).
    record: write the run to this MCAP session (surface every step, tool pose and force; see
    gfem_ros/session.py): `gfem view` shows it, `gfem replay` re-runs and compares it.
    """
    run_args = {k: v for k, v in locals().items() if k not in ("progress", "csv_path", "export_surface", "export_tets", "record")}
    import warp as wp

    from .device import init, prepare_kernels
    from .metrics import scene_metrics
    from .scene import load_scene
    from .state import State

    dev = init(device)
    scene = load_scene(scene_name, resolution=resolution)
    if material is not None:
        from dataclasses import replace as _replace

        if material not in MATERIAL_PRESETS:
            raise GfemError(f"material {material!r}; allowed: {', '.join(MATERIAL_PRESETS)}")
        scene = _replace(scene, material=MATERIAL_PRESETS[material])
    steps = scene.steps if steps is None else steps
    dt = scene.dt if dt is None else dt
    solver_name = solver or ("direct" if static else scene.solver.get("name", "multigrid"))
    auto = full_scene = None
    prepare_kernels(dev)
    if solver_name == "auto":  # measure, then simulate the chosen model (maybe a coarser sim mesh)
        from .auto import choose

        auto = choose(scene, dev, log=_progress if progress else None)
        full_scene, scene = scene, auto.scene
        if progress:
            _progress(f"solver auto: {auto.reason}")
    model = scene.build_model(device=dev)
    if auto is not None:
        from .scene import solver_from_config

        sim = solver_from_config(dict(auto.solver), model)
    else:
        sim = scene.make_solver(model, name=solver_name, grid=grid, preset=preset)
    state_0, state_1 = State(model), State(model)
    control = scene.make_control(model)
    indenter = None
    plastic = model.plasticity is not None
    if tool is not None:
        if indent is None or not indent > 0.0:
            raise GfemError("--tool needs --indent DEPTH (metres, > 0)")
        indenter = indentation_tool(scene, tool, tool_radius, indent)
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
        if indenter is not None:
            # Press in four increments: each Newton solve then starts near its answer.
            from dataclasses import replace as _replace

            for k in range(1, 5):
                control.set_tools([_replace(indenter, position=indenter.position + np.array([0.0, 0.0, (1 - k / 4) * indent]))])
                info = sim.solve_static(state_0, control, tol=1e-9)
        else:
            info = sim.solve_static(state_0, control)
        result.update(static=True, steps=0, static_iterations=info["iterations"], static_residual=info["residual"],
                      static_converged=info["converged"], solve_ms=1e3 * (time.perf_counter() - t0))
    else:
        last_report = time.perf_counter()
        rows = []
        recorder = None
        if record:
            from gfem_ros.session import RunRecorder  # ROS message definitions, no middleware

            recorder = RunRecorder(record, run_args, scene, model)
        for k in range(steps):
            if indenter is not None:
                from dataclasses import replace as _replace

                lift = indent - indent_schedule((k + 1) / steps, indent, tool_radius, plastic)
                control.set_tools([_replace(indenter, position=indenter.position + np.array([0.0, 0.0, lift]))])
            elif scene.tools:
                control.set_tools(scene.tools_at((k + 1) * dt))  # backward Euler: end-of-step pose
            wp.synchronize_device(dev)
            t0 = time.perf_counter()
            sim.step(state_0, state_1, control, dt)
            wp.synchronize_device(dev)
            step_ms.append(1e3 * (time.perf_counter() - t0))
            state_0, state_1 = state_1, state_0
            if recorder is not None:
                recorder.write_step(sim, state_0, control, (k + 1) * dt)
            if csv_path:
                rows.append(_csv_row(scene, sim, state_0, control, (k + 1) * dt))
            if progress and time.perf_counter() - last_report > 2.0:
                _progress(f"step {k + 1}/{steps}, median {np.median(step_ms):.2f} ms/step")
                last_report = time.perf_counter()
        result.update(static=False, steps=steps)
        if recorder is not None:
            recorder.close()
            result["record"] = str(record)
        if csv_path:
            _write_csv(csv_path, rows)
            result["csv"] = str(csv_path)
    positions = state_0.positions.numpy()
    damage = state_0.damage.numpy()
    if auto is not None:
        result["auto"] = auto.report()
        result["sim_tet_count"] = model.tet_count
        if auto.embedding is not None:  # report on the full-resolution geometry, embedded in the sim mesh
            scene, positions = full_scene, auto.embedding @ positions
            damage = np.zeros(scene.mesh.edges.shape[0], np.int32)  # coarsened only where nothing breaks
            result.update(node_count=scene.mesh.node_count, tet_count=scene.mesh.tet_count)
    result["finite"] = bool(np.all(np.isfinite(positions)))
    result["step_ms_median"] = float(np.median(step_ms)) if step_ms else None
    result["steps_per_s"] = 1e3 / result["step_ms_median"] if step_ms else None
    result.update(scene_metrics(scene, positions, damage))
    if export_surface or export_tets:
        from .visual import build_visual_surface, export_surface as write_surface, export_tet_mesh

        cut = state_0.cut_parameter.numpy() if damage.shape == state_0.damage.shape else None
        if export_surface:
            surface = build_visual_surface(scene.mesh, damage, cut)
            write_surface(export_surface, surface, positions)
            result["surface"] = str(export_surface)
        if export_tets:
            export_tet_mesh(export_tets, scene.mesh, positions, damage)
            result["tet_mesh"] = str(export_tets)
    if scene.tools or indenter is not None:
        force, torque, _ = sim.contact_wrench(state_0, control)
        result["tool_force_n"] = force.tolist()
        result["tool_torque_nm"] = torque.tolist()
    if indenter is not None:
        result.update(tool=tool, tool_radius_m=tool_radius, indent_m=indent, force_n=float(force[0][2]))
        if tool == "sphere" and not plastic:
            result["hertz_force_n"] = hertz_force(scene, tool_radius, indent)
        if plastic and not static:
            result["dent_depth_m"] = dent_depth(scene, indenter, positions)
    if plastic:
        alpha = model.plasticity.plastic_strain()
        result["plastic_strain_max"] = float(alpha.max())
        result["plastic_tets"] = int(np.count_nonzero(alpha))
    return result


def indent_schedule(fraction: float, indent: float, radius: float, plastic: bool) -> float:
    """Depth [m] of the tool tip below the rest surface at `fraction` of the run (< 0: above).

    Elastic: a steady descent to `indent`. Plastic: in over the first 40 %, held to 50 %, out to a
    radius above the surface by 70 %, then the body settles with the tool clear of it."""
    if not plastic:
        return fraction * indent
    if fraction <= 0.4:
        return indent * fraction / 0.4
    if fraction <= 0.5:
        return indent
    if fraction <= 0.7:
        return indent - (indent + radius) * (fraction - 0.5) / 0.2
    return -radius


def dent_depth(scene, indenter, positions) -> float:
    """How far [m] the surface point under the tool's axis sits below its rest height: the node
    of the rest surface closest to the axis, among the highest ones (the top the tool meets)."""
    X = scene.mesh.vertices
    axis = indenter.position[:2]
    radial = np.linalg.norm(X[:, :2] - axis, axis=1)
    top = X[:, 2] >= X[:, 2].max() - 0.5 * indenter.radius  # the cap the tool presses
    i = np.flatnonzero(top)[np.argmin(radial[top] + 1e-9 * (X[top, 2].max() - X[top, 2]))]
    return float(X[i, 2] - positions[i, 2])


def _csv_row(scene, sim, state, control, t) -> dict:
    from .metrics import probe_values

    from .metrics import pieces

    positions = state.positions.numpy()
    damage = state.damage.numpy()
    row = {"time_s": t, "damaged_edges": int(np.count_nonzero(damage))}
    if row["damaged_edges"] or sim.fracture is not None:
        row["pieces"] = pieces(scene.mesh, damage)[0]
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
    for key in ("tip_deflection_m", "analytic_tip_deflection_m", "volume_change", "pieces", "debris_nodes", "damaged_edges",
                "force_n", "hertz_force_n", "dent_depth_m", "plastic_strain_max", "plastic_tets"):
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
    p.add_argument("--solver", choices=["multigrid", "direct", "pcg", "jacobi", "explicit"])
    p.add_argument("--grid", help="Galerkin grid, coarse to fine, e.g. 50/all or 50/1000/all")
    p.add_argument("--preset", choices=["paper", "vcycle"], help="multigrid cycle preset")
    p.add_argument("--resolution", help="5k, 35k, 160k or a tet count")
    p.add_argument("--static", action="store_true", help="solve for static equilibrium instead of stepping")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--csv", help="write one row per step (time, damage, probes, tool forces) to this CSV file")
    p.add_argument("--tool", choices=["sphere", "capsule", "blade"], help="press a tool into the top face (with --indent)")
    p.add_argument("--tool-radius", type=float, default=0.005, help="tool radius [m] (default 0.005)")
    p.add_argument("--indent", type=float, help="indentation depth [m] of --tool")
    p.add_argument("--material", choices=sorted(MATERIAL_PRESETS),
                   help="replace the scene's material by a named one (ductile: clay-like, a dent stays)")
    p.add_argument("--export-surface", help="write the final visual surface (.obj, .ply, .stl)")
    p.add_argument("--export-tets", help="write the final tet mesh with damage (.vtu, .msh, ...)")
    p.add_argument("--record", help="record the run to this MCAP session (gfem view / gfem replay it)")


def _cmd_run(args) -> int:
    resolution = args.resolution
    if resolution is not None and resolution.isdigit():
        resolution = int(resolution)
    sink = sys.stderr if args.json else sys.stdout
    with contextlib.redirect_stdout(sink):  # Warp's compile messages must not mix with the JSON
        result = run_scene(args.scene, steps=args.steps, device=args.device, solver=args.solver, grid=args.grid,
                           preset=args.preset, resolution=resolution, static=args.static, dt=args.dt, csv_path=args.csv,
                           tool=args.tool, tool_radius=args.tool_radius, indent=args.indent,
                           export_surface=args.export_surface, export_tets=args.export_tets, record=args.record,
                           material=args.material)
    if args.json:
        print(json.dumps(_jsonable(result)))
    else:
        print(_summary(result))
    return 0 if result["finite"] else 3


def _jsonable(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _cmd_demo(args) -> int:
    from gfem_ros.demo import print_summary, run_demo  # ROS only for this command

    record = None if args.no_record else (args.record or time.strftime("sessions/demo-%Y%m%d-%H%M%S.mcap"))
    if record:
        from pathlib import Path

        Path(record).parent.mkdir(parents=True, exist_ok=True)
    result = run_demo(args.duration, args.motion, args.scene, args.resolution, args.device, args.rate, record)
    if args.json:
        print(json.dumps(result))
    else:
        print_summary(result)
        if record:
            print(f"  recorded     {record}")
            print(f"  open it in Rerun:  .venv/bin/gfem view {record}     (or --save out.rrd, then: .venv/bin/rerun out.rrd)")
            print(f"  replay it:         .venv/bin/gfem replay {record}")
    return 0


def _cmd_session(args) -> int:
    from pathlib import Path

    if not Path(args.session).exists():
        raise GfemError(f"session {args.session!r} does not exist")
    if args.command == "replay":
        from gfem_ros.session import replay

        result = replay(args.session, device=args.device)
        ok = result["wrench_max_relative_deviation"] <= args.tolerance and result["topology_reproduced"]
        result["tolerance"], result["reproduced"] = args.tolerance, ok
        if args.json:
            print(json.dumps(result))
        else:
            print(f"replayed {result['steps']} steps of {args.session} on {result['device']}: wrench max deviation "
                  f"{result['wrench_max_deviation_n']:.3g} N ({result['wrench_max_relative_deviation']:.3g} of the largest "
                  f"{result['wrench_max_n']:.3g} N), surface {result['surface_max_deviation_m']:.3g} m over "
                  f"{result['surface_frames']} frames, topology {'reproduced' if result['topology_reproduced'] else 'DIFFERENT'}")
        return 0 if ok else 1
    if args.command == "play":
        from gfem_ros.player import play

        result = play(args.session, rate=args.rate)
        print(json.dumps(result))
        return 0
    from gfem_ros.viewer import to_rerun

    to_rerun(args.session, rrd_path=args.save, spawn=args.save is None)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="gfem", description="Galerkin multigrid + graph-based FEM soft-tissue simulation")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    from . import bench

    bench.add_parser(sub)
    d = sub.add_parser("demo", help="run gfem_node with the scripted teleop device for a few seconds (ROS 2)")
    d.add_argument("--duration", type=float, default=6.0, help="seconds of scripted motion (default 6)")
    d.add_argument("--motion", default="palpate", help="hold, palpate, drag, cut or tear (default palpate)")
    d.add_argument("--scene", default="block")
    d.add_argument("--resolution", default="2000", help="tets (default 2000: real time on a laptop CPU)")
    d.add_argument("--device", default="cpu")
    d.add_argument("--rate", type=float, default=50.0, help="simulation rate [Hz] (default 50)")
    d.add_argument("--json", action="store_true", help="print the measurements as one JSON object")
    d.add_argument("--record", help="record the session to this MCAP file (default: sessions/demo-<time>.mcap)")
    d.add_argument("--no-record", action="store_true", help="do not record the session")
    r = sub.add_parser("replay", help="re-simulate a recorded session and compare with the recording")
    r.add_argument("session", help="session .mcap (or rosbag2 folder)")
    r.add_argument("--device", default="cpu")
    r.add_argument("--json", action="store_true")
    r.add_argument("--tolerance", type=float, default=1e-6,
                   help="largest relative wrench deviation accepted (exit 1 above it; default 1e-6)")
    pl = sub.add_parser("play", help="publish a session's input topics with their original timing (ROS 2)")
    pl.add_argument("session")
    pl.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    v = sub.add_parser("view", help="show a session in Rerun (or --save it as .rrd)")
    v.add_argument("session")
    v.add_argument("--save", help="write a Rerun .rrd file instead of opening the viewer")
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "demo":
            return _cmd_demo(args)
        if args.command in ("replay", "play", "view"):
            return _cmd_session(args)
        return bench.main(args)
    except GfemError as exc:
        print(f"gfem: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
