"""`gfem bench fracture`: step time with fracture off, and on with 0, 10 and 1000 damaged edges."""

from __future__ import annotations

from dataclasses import replace
import time

import numpy as np

from gfem_app.bench.common import device_name
from gfem_app.bench.step import _time_steps
from gfem_sim.device import init
from gfem_sim.kernels import prepare_kernels
from gfem_sim.model import build_model
from gfem_sim.scene.scene import load_scene
from gfem_sim.state import State


def bench_fracture(cases, preset="paper", device=None, steps=50, warmup=5, log=print):
    """Fracture off vs on, and on with 0 / 10 / 1000 damaged edges: the pass must cost the same."""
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
                   "device": device_name(dev), "step_ms_median": ms, "steps_per_s": 1e3 / ms,
                   "damaged_edges_end": int(np.count_nonzero(final.damage.numpy())),
                   "handle_rebuilds": getattr(solver, "handle_rebuilds", 0), "graph": bool(solver.use_graph)}
            rows.append(row)
            log(f"[gfem] {scene.name} {model.tet_count} tets {grid} {label}: {ms:.3f} ms/step ({1e3 / ms:.0f}/s)"
                + (f", handle rebuild {rebuild_ms:.1f} ms" if rebuild_ms else ""))
    return rows




def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)




def fracture_markdown(rows) -> str:
    paper = {"charpy": "152.5 fps (graph-based FEM alone: 4.7)", "steak": "24.7 fps"}
    lines = ["| scene | tets | grid | case | device | ms/step | steps/s | handle rebuild ms | paper (RTX 2060) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rebuild = f"{r['handle_rebuild_ms']:.1f}" if r.get("handle_rebuild_ms") else "-"
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['case']} | {r['device']} | {r['step_ms_median']:.3f} | "
                     f"{r['steps_per_s']:.0f} | {rebuild} | {paper.get(r['scene'], '-')} |")
    return "\n".join(lines)
