"""Where a step's time goes: each phase captured in its own CUDA graph and replayed.

    python -m benchmarks.profile_step --device cuda --resolution 35k --grid 50/all --out prof.json

Phases: assemble (element pass + mass + right-hand side), prepare (smoother data and Galerkin
coarse operators), solve (the V-cycle), and the whole step; plus the coarse CG alone, fused
(`linalg.FixedIterationCG`) against `warp.optim.linear.cg` at the same iteration count. With
`--preset accurate` (MG-PCG), instead of the coarse CG: the parts of one CG iteration (the
V-cycle, its fine smoothing, one SpMV, the coarsest Cholesky solve and factorisation).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import gfem_sim
from gfem_sim.fem import assembly
from gfem_sim.kernels import prepare_kernels
from gfem_sim.scene.scene import load_scene


def _timed(fn, device, repeats):
    import warp as wp

    fn()  # load modules, warm caches
    wp.synchronize_device(device)
    graph = None
    if device.is_cuda:
        with wp.ScopedCapture(device=device) as cap:
            fn()
        graph = cap.graph
    times = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t = time.perf_counter()
        if graph is not None:
            wp.capture_launch(graph)
        else:
            fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def kernel_times(fn, device, repeats=20):
    """GPU time per step of each kernel, memset and copy (Warp's CUDA activity timing, uncaptured
    launches: the sum exceeds the graph's step time by nothing but the gaps between launches)."""
    import warp as wp

    totals, counts = {}, {}
    wp.synchronize_device(device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    for _ in range(repeats):
        fn()
    results = wp.timing_end()
    for r in results:
        totals[r.name] = totals.get(r.name, 0.0) + r.elapsed / repeats
        counts[r.name] = counts.get(r.name, 0) + 1
    rows = sorted(({"name": k, "ms_per_step": v, "calls_per_step": counts[k] / repeats} for k, v in totals.items()),
                  key=lambda row: -row["ms_per_step"])
    return {"total_ms": sum(totals.values()), "top": rows[:25]}


def profile(device_name, resolution, grid, preset, repeats):
    import warp as wp
    import warp.optim.linear as wpl

    dev = gfem_sim.init(device_name)
    prepare_kernels(dev)
    scene = load_scene("hanging_sphere", resolution=resolution)
    model = scene.build_model(dev)
    solver = scene.make_solver(model, name="multigrid", grid=grid, preset=preset)
    s0, s1, control = gfem_sim.State(model), gfem_sim.State(model), gfem_sim.Control(model)
    dt, n = scene.dt, model.node_count
    for _ in range(3):
        solver.step(s0, s1, control, dt)
        s0, s1 = s1, s0

    def assemble():
        wp.launch(assembly.linearization_point, dim=n, inputs=[s0.positions, solver.v_k, dt, 0.0, 1], outputs=[solver.x_lin, solver.w, solver.x_end], device=dev)
        solver._assemble(solver.x_lin, solver.w, dt * dt, 1.0, control, s0.velocities, dt, 1.0)

    def prepare():
        solver.linear.prepare(solver.A)

    def solve():
        solver.dv.zero_()
        solver.linear.solve(solver.A, solver.b, solver.dv)

    def step():
        solver._step(s0, s1, control, dt)

    out = {"device": dev.name if dev.is_cuda else "cpu", "tet_count": model.tet_count, "node_count": n, "grid": grid, "preset": preset}
    for name, fn in (("assemble_ms", assemble), ("prepare_ms", prepare), ("solve_ms", solve), ("step_ms", step)):
        out[name] = _timed(fn, dev, repeats)

    if dev.is_cuda:
        out["kernels"] = kernel_times(step, dev, repeats=20)

    mg = getattr(solver.linear, "multigrid", solver.linear)
    if mg is not solver.linear:  # MG-PCG (preset accurate): what one CG iteration costs, by part
        out.update(_pcg_parts(solver, mg, dev, repeats))
        return out
    coarsest = mg.levels[-1]
    iters = mg.options.coarse_iterations
    fused = lambda: mg._cg.solve(coarsest.A, coarsest.smoother.dinv, coarsest.b, coarsest.x)  # noqa: E731
    ref = wpl.cg(coarsest.A, coarsest.b, coarsest.x, tol=0.0, maxiter=iters, check_every=0, use_cuda_graph=False, run=False)
    out["coarse_unknowns"] = 12 * coarsest.count
    out["coarse_cg_fused_ms"] = _timed(fused, dev, repeats)
    out["coarse_cg_warp_ms"] = _timed(lambda: ref(), dev, repeats)
    return out


def _pcg_parts(solver, mg, dev, repeats):
    """One MG-PCG iteration is a fine SpMV, a symmetric V-cycle and a few dot products and axpys;
    the V-cycle is 2 x pre_sweeps fine smoothing sweeps, the coarse levels and the coarsest
    (dense Cholesky) solve. Each part timed alone, on the step's last matrix."""
    import warp as wp

    from gfem_sim.linalg import sparse

    A, sweeps = solver.A, mg.options.pre_sweeps
    r, z, y = wp.clone(solver.b), wp.zeros_like(solver.b), wp.zeros_like(solver.b)
    coarsest = mg.levels[-1]
    parts = {
        "pcg_newton_iterations": solver.last_newton_iterations,
        "pcg_cg_iterations": solver.last_linear_iterations,
        "pcg_vcycle_ms": _timed(lambda: mg.precondition(A, r, z, sweeps), dev, repeats),
        "pcg_fine_smoothing_ms": _timed(lambda: mg.fine_smoother.smooth(A, r, z, 2 * sweeps), dev, repeats),
        "pcg_spmv_ms": _timed(lambda: sparse.residual(A, r, z, y), dev, repeats),
        "pcg_coarsest_solve_ms": _timed(lambda: mg._solve_coarsest(coarsest), dev, repeats),
        "coarse_unknowns": 12 * coarsest.count,
        "levels": [lvl.count for lvl in mg.levels],
    }
    if mg._dense is not None:
        parts["pcg_coarsest_factor_ms"] = _timed(lambda: mg._dense.factor(coarsest.A), dev, max(repeats // 10, 3))
    return parts


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda")
    p.add_argument("--resolutions", default="35k,160k")
    p.add_argument("--grids", default="50/all,50/1000/all")
    p.add_argument("--preset", default="paper")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--out")
    args = p.parse_args(argv)
    rows = []
    for res in args.resolutions.split(","):
        for grid in args.grids.split(","):
            row = profile(args.device, res, grid, args.preset, args.repeats)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
