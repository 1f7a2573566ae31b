"""Free motion kept at scale: does a body that touches nothing fall as the converged solve says?

    python -m benchmarks.free_fall --cells 10 --device cpu --out docs/results/free_fall_5k_cpu.json

Two cases (issue 16), each 10 steps of dt = 1/30 s under gravity, E = 1e8 Pa, nu = 0.49:
  stiff block   an unclamped 10 cm cube (n^3 Kuhn cells, 6 n^3 tets)
  cut piece     the same cube 5 cm beside a clamped one, touching nothing (a piece cut free;
                2 x 6 n^3 tets)
Per method: the free body's mean drop over the reference's, the largest node deviation from the
reference over the reference's drop (the 1 % criterion of `tests/test_mg_pcg.py`, which checks it
on 384-tet boxes), the step's median time and the last step's Newton / CG counts. The reference
is `trajectory.CONFIGS["mg_pcg_converged"]` (Newton and MG-PCG to 1e-10) where the host LU is
too slow (`--reference direct` for small meshes).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

import gfem_sim.mesh as mesh
from gfem_sim import build_model, Control, Material, State
from gfem_sim.kernels import prepare_kernels
from gfem_sim.scene.solver_options import solver_from_config
from gfem_sim.trajectory import CONFIGS

STIFF = Material("neohookean", 1.0e8, 0.49, 1000.0)
METHODS = ("mg_accurate", "mg", "pcg50", "pcg200")


def _case(name: str, cells: int, device):
    box = mesh.box((0.1, 0.1, 0.1), (cells, cells, cells))
    if name == "stiff block":
        return build_model(box, STIFF, np.zeros(box.node_count, bool), device=device), np.arange(box.node_count)
    other = mesh.box((0.1, 0.1, 0.1), (cells, cells, cells), origin=(0.15, 0.0, 0.0))
    m = mesh.validate(np.vstack([box.vertices, other.vertices]), np.vstack([box.tets, other.tets + box.node_count]))
    clamped = (m.vertices[:, 2] < 1e-9) & (m.vertices[:, 0] < 0.11)
    return build_model(m, STIFF, clamped, device=device), np.arange(box.node_count, m.node_count)


def _fall(model, cfg: dict, steps: int, dt: float):
    solver = solver_from_config(cfg, model)
    a, b, control = State(model), State(model), Control(model)
    times = []
    for _ in range(steps):
        wp.synchronize_device(model.device)
        t0 = time.perf_counter()
        solver.step(a, b, control, dt)
        wp.synchronize_device(model.device)
        times.append(time.perf_counter() - t0)
        a, b = b, a
    counts = {k: getattr(solver, f"last_{k}", None) for k in ("newton_iterations", "linear_iterations")}
    return a.positions.numpy() - model.mesh.vertices, float(np.median(times[1:] or times)) * 1e3, counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cells", type=int, default=10, help="Kuhn cells per cube edge (6 n^3 tets a cube)")
    p.add_argument("--device", default=None)
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--reference", default="mg_pcg_converged")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    device = wp.get_device(args.device)
    prepare_kernels(device)
    dt, rows = 1.0 / 30.0, []
    for case in ("stiff block", "cut piece"):
        model, free = _case(case, args.cells, device)
        ref, ref_ms, _ = _fall(model, CONFIGS[args.reference].solver, args.steps, dt)
        drop = -ref[free, 2].mean()
        print(f"{case}: {model.tet_count} tets, reference {args.reference} drop {drop:.5f} m ({ref_ms:.1f} ms/step)")
        for name in args.methods.split(","):
            moved, ms, counts = _fall(model, CONFIGS[name].solver, args.steps, dt)
            row = {"case": case, "tets": model.tet_count, "method": name, "label": CONFIGS[name].label,
                   "drop_ratio": float(-moved[free, 2].mean() / drop),
                   "max_deviation": float(np.linalg.norm(moved - ref, axis=1).max() / drop),
                   "step_ms_median": ms, "reference": args.reference, "reference_drop_m": float(drop),
                   "reference_step_ms_median": ref_ms, **counts}
            row["within_1_percent"] = row["max_deviation"] <= 1e-2
            rows.append(row)
            print(f"  {name:14s} drop {row['drop_ratio']:.4f} of the reference, deviation {row['max_deviation']:.2e}"
                  f" ({'ok' if row['within_1_percent'] else 'FAILS 1 %'}), {ms:.2f} ms/step, {counts}")
    result = {"device": device.name if device.is_cuda else "cpu", "cells": args.cells, "dt": dt, "steps": args.steps,
              "material": {"E": STIFF.youngs_modulus, "nu": STIFF.poisson_ratio}, "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
