"""`gfem run`: one scene simulated headless, and the summary it prints (JSON or text)."""

from __future__ import annotations

import csv
from dataclasses import replace as _replace
import logging
import math
import time

import numpy as np
import warp as wp

from gfem_ros.recording.session import RunRecorder
from gfem_sim.accuracy import accuracy_warnings
from gfem_sim.auto import choose
from gfem_sim.device import init
from gfem_sim.errors import GfemError
from gfem_sim.fem.material import MATERIAL_PRESETS
from gfem_sim.indentation import contact_point, dent_depth, hertz_force, indent_schedule, indentation_tool
from gfem_sim.kernels import prepare_kernels
from gfem_sim.metrics import pieces, probe_values, scene_metrics
from gfem_sim.scene.scene import load_scene
from gfem_sim.scene.solver_options import solver_from_config
from gfem_sim.state import State
from gfem_sim.export import export_surface as write_surface, export_tet_mesh
from gfem_sim.visual import build_visual_surface

__all__ = ["jsonable", "run_scene", "summary"]

log = logging.getLogger("gfem")


def _progress(message: str) -> None:
    log.info(message)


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
    gfem_ros/recording/session.py): `gfem view` shows it, `gfem replay` re-runs and compares it.
    """
    run_args = {k: v for k, v in locals().items() if k not in ("progress", "csv_path", "export_surface", "export_tets", "record")}

    dev = init(device)
    scene = load_scene(scene_name, resolution=resolution)
    if material is not None:
        if material not in MATERIAL_PRESETS:
            raise GfemError(f"material {material!r}; allowed: {', '.join(MATERIAL_PRESETS)}")
        scene = _replace(scene, material=MATERIAL_PRESETS[material])
    steps = scene.steps if steps is None else steps
    dt = scene.dt if dt is None else dt
    solver_name = solver or ("direct" if static else scene.solver.get("name", "multigrid"))
    auto = full_scene = None
    prepare_kernels(dev)
    if solver_name == "auto":  # measure, then simulate the chosen model (maybe a coarser sim mesh)

        auto = choose(scene, dev, log=_progress if progress else None)
        full_scene, scene = scene, auto.scene
        if progress:
            _progress(f"solver auto: {auto.reason}")
    model = scene.build_model(device=dev)
    if auto is not None:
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
    # Said before the run, which may be long: what this mesh cannot resolve.
    warnings = accuracy_warnings(scene, contact_point(scene), tool_radius, indent) if indenter else accuracy_warnings(scene)
    for warning in warnings:
        log.warning(f"warning: {warning}")
    result = {
        "scene": scene.name,
        "device": str(dev),
        "solver": sim.name,
        "grid": getattr(getattr(sim, "hierarchy", None), "grid", None),
        "node_count": model.node_count,
        "tet_count": model.tet_count,
        "dt": dt,
        "warnings": warnings,
    }
    step_ms = []
    if static:
        t0 = time.perf_counter()
        if indenter is not None:
            # Press in increments of at most a quarter of the tool radius: pressed at once, a thin blade
            # pushes surface nodes past its axis and finds another equilibrium; a sphere pressed less
            # than R / 4 needs one solve (docs/accuracy.md).
            increments = max(1, math.ceil(4.0 * indent / tool_radius - 1e-9))
            for k in range(1, increments + 1):
                lift = (1 - k / increments) * indent
                control.set_tools([_replace(indenter, position=indenter.position + np.array([0.0, 0.0, lift]))])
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
            recorder = RunRecorder(record, run_args, scene, model)
        for k in range(steps):
            if indenter is not None:
                lift = indent - indent_schedule((k + 1) / steps, indent, tool_radius, plastic)
                control.set_tools([_replace(indenter, position=indenter.position + np.array([0.0, 0.0, lift]))])
            elif scene.tools:
                control.set_tools(scene.tools_at((k + 1) * dt), previous=scene.tools_at(k * dt))  # backward Euler: end-of-step pose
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
    if static and "analytic_tip_deflection_m" in result:  # a dynamic run's tip still swings
        result["tip_deflection_error"] = result["tip_deflection_m"] / result["analytic_tip_deflection_m"] - 1.0
    if (export_surface or export_tets) and not result["finite"]:
        result["exports_skipped"] = "positions are not finite: the run diverged"  # a mesh of NaNs is no result
    elif export_surface or export_tets:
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
            if static:
                result["force_error"] = result["force_n"] / result["hertz_force_n"] - 1.0
        if plastic and not static:
            result["dent_depth_m"] = dent_depth(scene, indenter, positions)
    if plastic:
        alpha = state_0.plastic_strain()
        result["plastic_strain_max"] = float(alpha.max())
        result["plastic_tets"] = int(np.count_nonzero(alpha))
    return result


def _csv_row(scene, sim, state, control, t) -> dict:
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
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["time_s"])
        writer.writeheader()
        writer.writerows(rows)


def summary(result: dict) -> str:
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
    if "tip_deflection_error" in result:
        lines.append(f"  tip deflection vs Euler-Bernoulli: {100 * result['tip_deflection_error']:+.2f} %")
    if "force_error" in result:
        lines.append(f"  force vs Hertz: {100 * result['force_error']:+.2f} %")
    if "tip_deflection_m" in result and not result["static"]:
        lines.append("  (dynamic tip position; compare with Euler-Bernoulli using --static)")
    lines.extend(f"  warning: {warning}" for warning in result["warnings"])
    if not result["finite"]:
        lines.append("  DIVERGED: non-finite positions" + ("; no surface or tet mesh written" if "exports_skipped" in result else ""))
    return "\n".join(lines)


def jsonable(value):
    """`value` with every non-finite float, at any depth, as None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return None if isinstance(value, float) and not math.isfinite(value) else value
