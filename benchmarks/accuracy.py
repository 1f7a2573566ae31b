"""The accuracy study behind docs/accuracy.md, on the CPU.

    python -m benchmarks.accuracy --out docs/results/accuracy_cpu.json [--parts readme,cost,cantilever,hertz,contact]

readme      the README's two accuracy examples exactly as written (`gfem run ...`), at full size
cost        static solve and multigrid step [ms] of the cantilever and the block at their default
            resolution, against the defaults they replaced (5k, Kuhn split, block graded 16x),
            measured in the same process
cantilever  tip deflection against Euler-Bernoulli for both splits on lattices of 4 to 10 cells across
hertz       the README's sphere (R 10 mm, 0.8 mm) on the whole block, against resolution, both meshes
contact     depth sweeps (0.3 to 1.2 mm) on the block's quarter with symmetry planes (four times the
            resolution for the cost): how the force behaves against the cells across the contact patch

Prints one line per measurement on stderr and writes everything as JSON (--out).
"""

from __future__ import annotations

import argparse
from importlib import resources
import json
from pathlib import Path
import sys
import tempfile
import time

import numpy as np
import yaml

from gfem_app.bench.common import device_name, log
from gfem_app.run import run_scene
from gfem_sim import Control, SolverDirect, State, build_model, init
import gfem_sim.mesh as gm
from gfem_sim.accuracy import contact_cells_across
from gfem_sim.fem.contact import Tool
from gfem_sim.indentation import contact_point, hertz_force
from gfem_sim.metrics import euler_bernoulli_tip_deflection, tip_deflection
from gfem_sim.scene.scene import load_scene

PARTS = ("readme", "cost", "cantilever", "hertz", "contact")
HERTZ = {"tool": "sphere", "tool_radius": 0.01, "indent": 0.0008}  # the README's example


def _run(**kwargs) -> dict:
    """`run_scene` on the CPU, with its wall and process CPU time [s] (the machine may be shared:
    CPU time is what the run itself used)."""
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_scene(**kwargs, device="cpu", progress=False)
    return dict(result, wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)


def _before(name: str, folder: Path) -> str:
    """Built-in scene `name` as it was before issue 22: Kuhn split, the block graded 16x (a file in `folder`)."""
    data = yaml.safe_load(resources.files("gfem_sim.scenes").joinpath(f"{name}.yaml").read_text())
    data["mesh"]["split"] = "kuhn"
    if "grading" in data["mesh"]:
        data["mesh"]["grading"]["ratio"] = 16.0
    path = folder / f"{name}_before.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def readme() -> list[dict]:
    rows = []
    for label, kwargs in (("cantilever --static --resolution 20000", dict(scene_name="cantilever", static=True, resolution=20000)),
                          ("block --tool sphere --tool-radius 0.01 --indent 0.0008 --static", dict(scene_name="block", static=True, **HERTZ))):
        r = _run(**kwargs)
        error = r.get("tip_deflection_error", r.get("force_error"))
        rows.append({"example": f"gfem run {label} --json", "tet_count": r["tet_count"], "node_count": r["node_count"],
                     "error": error, "solve_ms": r["solve_ms"], "run_wall_s": r["wall_s"], "run_cpu_s": r["cpu_s"],
                     "warnings": r["warnings"]})
        log(f"[accuracy] {rows[-1]['example']}: {r['tet_count']} tets, error {100 * error:+.2f} %, {r['solve_ms'] / 1e3:.1f} s")
    return rows


def cost(folder: Path, steps: int) -> list[dict]:
    rows = []
    for scene in ("cantilever", "block"):
        tool = HERTZ if scene == "block" else {}  # the block pressed by the README's sphere (descending, when stepping)
        for label, kwargs in (("before", dict(scene_name=_before(scene, folder), resolution=5000)), ("now", dict(scene_name=scene))):
            static = _run(**kwargs, static=True, **tool)
            dynamic = _run(**kwargs, steps=steps, **tool)
            error = static.get("tip_deflection_error", static.get("force_error"))
            rows.append({"scene": scene, "default": label, "tet_count": static["tet_count"], "node_count": static["node_count"],
                         "static_error": error, "static_solve_ms": static["solve_ms"], "static_run_cpu_s": static["cpu_s"],
                         "step_ms_median": dynamic["step_ms_median"], "steps": steps, "stepping_run_cpu_s": dynamic["cpu_s"]})
            log(f"[accuracy] {scene} ({label}): {static['tet_count']} tets, static {static['solve_ms'] / 1e3:.1f} s "
                f"(error {100 * error:+.2f} %), multigrid step {dynamic['step_ms_median']:.0f} ms")
    return rows


def cantilever(dev) -> list[dict]:
    scene = load_scene("cantilever")
    m = scene.material
    reference = euler_bernoulli_tip_deflection(1.0, 0.1, 0.1, m.youngs_modulus, m.density, 9.81)
    rows = []
    for cells in ((40, 4, 4), (43, 4, 5), (50, 5, 5), (60, 6, 6), (69, 7, 7), (80, 8, 8), (100, 10, 10)):
        for split in ("kuhn", "five"):
            mesh = gm.beam(1.0, 0.1, 0.1, cells=cells, split=split)
            model = build_model(mesh, m, mesh.vertices[:, 0] < 1e-6, (0.0, 0.0, -9.81), device=dev)
            state = State(model)
            t0 = time.perf_counter()
            info = SolverDirect(model).solve_static(state, Control(model))
            tip = tip_deflection(mesh, state.positions.numpy())
            rows.append({"cells": list(cells), "split": split, "tet_count": mesh.tet_count, "error": tip / reference - 1.0,
                         "converged": info["converged"], "solve_ms": 1e3 * (time.perf_counter() - t0)})
            log(f"[accuracy] cantilever {cells} {split}: {mesh.tet_count} tets, {100 * rows[-1]['error']:+.2f} %")
    return rows


def hertz(folder: Path, full: bool) -> list[dict]:
    old = _before("block", folder)
    runs = [("now", "block", r) for r in (5000, 10000, 20000, 30000) + ((40000,) if full else ())]
    runs += [("before", old, r) for r in (5000, 20000, 30000)]
    rows = []
    for label, scene, resolution in runs:
        r = _run(scene_name=scene, resolution=resolution, static=True, **HERTZ)
        s = load_scene(scene, resolution=resolution)
        cells = contact_cells_across(s.mesh, contact_point(s), HERTZ["tool_radius"], HERTZ["indent"])
        rows.append({"mesh": label, "resolution": resolution, "tet_count": r["tet_count"], "node_count": r["node_count"],
                     "cells_across": cells, "force_ratio": r["force_n"] / r["hertz_force_n"], "solve_ms": r["solve_ms"],
                     "run_cpu_s": r["cpu_s"]})
        log(f"[accuracy] block ({label}) {r['tet_count']} tets, {cells:.2f} cells across: F / F_Hertz {rows[-1]['force_ratio']:.4f}, "
            f"{r['solve_ms'] / 1e3:.0f} s")
    return rows


def _quarter(dev, block, half_cells: int, ratio: float, split: str):
    """The block's quarter x, y >= 0 (symmetry planes held in their normal component), graded
    towards the corner where the tool presses: half_cells per half side, twice that in depth."""
    axes = [gm.graded_axis(0.0, 0.05, half_cells, 0.0, ratio), gm.graded_axis(0.0, 0.05, half_cells, 0.0, ratio),
            gm.graded_axis(-0.1, 0.0, 2 * half_cells, 0.0, ratio)]
    mesh = gm.tensor_box(*axes, split=split)
    X = mesh.vertices
    held = np.zeros((mesh.node_count, 3), bool)
    held[X[:, 2] < -0.1 + 1e-9] = True
    held[X[:, 0] < 1e-12, 0] = True
    held[X[:, 1] < 1e-12, 1] = True
    return mesh, build_model(mesh, block.material, held, (0.0, 0.0, 0.0), device=dev)


def contact(dev) -> list[dict]:
    block = load_scene("block", resolution=1000)  # its material
    radius, depths = HERTZ["tool_radius"], [round(0.0001 * k, 4) for k in range(3, 13)]
    rows = []
    for half_cells, ratio, split in ((5, 8.0, "five"), (9, 8.0, "five"), (9, 16.0, "kuhn")):
        mesh, model = _quarter(dev, block, half_cells, ratio, split)
        X, e = mesh.vertices, mesh.edges
        mid = 0.5 * (X[e[:, 0]] + X[e[:, 1]])
        h = float(np.median(np.linalg.norm(X[e[:, 1]] - X[e[:, 0]], axis=1)[np.linalg.norm(mid, axis=1) < 2 * radius]))
        solver, state, control = SolverDirect(model), State(model), Control(model)
        for d in depths:  # deeper each time, each solve from the last (as indentation_tool's penalty)
            control.set_tools([Tool("sphere", radius, 0.0, 100 * block.material.youngs_modulus / h, smoothing=0.05 * h,
                                    position=np.array([0.0, 0.0, radius - d]))])
            info = solver.solve_static(state, control, tol=1e-9)
            force = 4.0 * solver.contact_wrench(state, control)[0][0][2]
            rows.append({"lattice": f"{2 * half_cells}^3 whole-block equivalent", "split": split, "grading": ratio,
                         "quarter_tets": mesh.tet_count, "depth_m": d, "cells_across": contact_cells_across(mesh, [0, 0, 0], radius, d),
                         "force_ratio": force / hertz_force(block, radius, d), "converged": info["converged"]})
        log(f"[accuracy] quarter {2 * half_cells}^3 {split} {ratio:g}: "
            + ", ".join(f"{r['force_ratio']:.3f}" for r in rows[-len(depths):]))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma separated, of {', '.join(PARTS)}")
    ap.add_argument("--steps", type=int, default=10, help="multigrid steps timed per scene (cost)")
    ap.add_argument("--full", action="store_true", help="also the 40k block (about 7 minutes more)")
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args(argv)
    dev = init("cpu")
    result = {"device": device_name(dev)}
    with tempfile.TemporaryDirectory() as tmp:
        for part in args.parts.split(","):
            t0 = time.perf_counter()
            if part == "readme":
                result[part] = readme()
            elif part == "cost":
                result[part] = cost(Path(tmp), args.steps)
            elif part == "cantilever":
                result[part] = cantilever(dev)
            elif part == "hertz":
                result[part] = hertz(Path(tmp), args.full)
            elif part == "contact":
                result[part] = contact(dev)
            else:
                raise SystemExit(f"unknown part {part!r}; use {', '.join(PARTS)}")
            log(f"[accuracy] {part}: {time.perf_counter() - t0:.0f} s")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({"out": args.out, "parts": [p for p in PARTS if p in result]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
