"""`gfem bench onestep`: time per step and one-step error against the converged step, per configuration.

For each scene (at one resolution) the converged reference (`SolverDirect`) steps the scenario
`steps` times from rest (the block's tool pressed in as in `gfem bench tradeoff`); from that
state each configuration (names from `gfem_sim.trajectory.CONFIGS`) and the reference take
one more step, and

    one_step_error = |d - d_ref| / |d_ref|     (d: that step's node displacements, all nodes)

Each configuration's step time is the median over its own `steps`-step run from rest (on the
device, synchronised around solver.step), whose trajectory error against the reference
(`trajectory.trajectory_errors`, maximum over the steps) is reported too, with the Newton and
linear iteration counts of the one step where the solver reports them. Results: docs/tradeoff.md.
"""

from __future__ import annotations

import numpy as np

from gfem_app.bench.common import add_output_arguments, compute_quietly, device_name, log, write_outputs
from gfem_sim.device import init
from gfem_sim.errors import GfemError
from gfem_sim.kernels import prepare_kernels
from gfem_sim.state import State
from gfem_sim.trajectory import CONFIGS, REFERENCE, build_scenario, make_solver, run_trajectory, trajectory_errors

__all__ = ["DEFAULT_CONFIGS", "add_parser", "bench_one_step", "main", "markdown_table"]

DEFAULT_CONFIGS = ("mg", "mg_pcg2", "mg_pcg4", "mg_pcg6", "mg_pcg6_chebyshev2", "mg_pcg6_jacobi", "mg_pcg6_coarse_cg", "mg_pcg6_newton",
                   "pcg50")


def _one_step(scenario, solver, start: State, control) -> np.ndarray:
    """Node displacements [m] of one step of `solver` from a copy of `start`."""
    model = scenario.model
    a, b = State(model), State(model)
    a.assign(start)
    solver.step(a, b, control, scenario.dt)
    return b.positions.numpy() - start.positions.numpy()


def bench_one_step(scenes=("hanging_sphere", "block"), resolution="5k", configs=DEFAULT_CONFIGS, steps=10, device=None,
                   log=log, reference=REFERENCE) -> list[dict]:
    """reference: the converged solve (`direct`: Newton + sparse LU on the host; `mg_pcg_converged`
    where the host LU is too slow: Newton to 1e-10 with MG-PCG to 1e-10 on the device)."""
    unknown = [name for name in (*configs, reference) if name not in CONFIGS]
    if unknown:
        raise GfemError(f"configs {unknown} unknown; allowed: {', '.join(CONFIGS)}")
    dev = init(device)
    prepare_kernels(dev)
    rows = []
    for scene_name in scenes:
        scenario = build_scenario(scene_name, resolution, dev, steps)
        rest = scenario.model.mesh.vertices
        log(f"{scene_name} {resolution}: reference {reference}")
        reference_run = run_trajectory(scenario, make_solver(CONFIGS[reference], scenario))
        start, control = reference_run["state"], reference_run["control"]
        control.set_tools(scenario.tools_at(steps + 1))
        d_ref = _one_step(scenario, make_solver(CONFIGS[reference], scenario), start, control)
        for name in configs:
            log(f"{scene_name} {resolution}: {name}")
            solver = make_solver(CONFIGS[name], scenario)
            run = run_trajectory(scenario, solver)
            control.set_tools(scenario.tools_at(steps + 1))
            d = _one_step(scenario, solver, start, control)
            errors = trajectory_errors(run["positions"], reference_run["positions"], rest)
            rows.append({
                "scene": scene_name, "resolution": resolution, "tet_count": scenario.model.tet_count,
                "config": name, "label": CONFIGS[name].label, "device": device_name(dev), "reference": reference,
                "step_ms": float(np.median(run["times_ms"])) if run["times_ms"] else float("nan"),
                "one_step_error": float(np.linalg.norm(d - d_ref) / max(np.linalg.norm(d_ref), 1e-300)),
                "trajectory_error_max": float(errors.max()) if errors.size else float("nan"),
                "failure": run["failure"],
                "newton_iterations": solver.last_newton_iterations,
                "linear_iterations": getattr(solver, "last_linear_iterations", None),
            })
    return rows


def markdown_table(rows) -> str:
    lines = ["| scene | tets | configuration | step [ms] | one-step error | trajectory error (max) | Newton | CG iterations |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        its = "-" if r["linear_iterations"] is None else str(r["linear_iterations"])
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['label']} | {r['step_ms']:.0f} | {r['one_step_error']:.1e} | "
                     f"{r['trajectory_error_max']:.1e} | {r['newton_iterations']} | {its} |")
    return "\n".join(lines) + "\n"


def add_parser(bsub) -> None:
    s = bsub.add_parser("onestep", help="time per step and one-step error against the converged step, per configuration")
    s.add_argument("--scenes", default="hanging_sphere,block")
    s.add_argument("--resolution", default="5k")
    s.add_argument("--configs", default=",".join(DEFAULT_CONFIGS), help="comma separated names from gfem_sim.trajectory.CONFIGS")
    s.add_argument("--steps", type=int, default=10, help="reference steps from rest before the compared step")
    s.add_argument("--reference", default=REFERENCE, help="the converged solve: direct (host LU) or mg_pcg_converged (device)")
    s.add_argument("--device", default=None)
    add_output_arguments(s)


def main(args) -> int:
    rows = compute_quietly(lambda: bench_one_step(args.scenes.split(","), args.resolution, args.configs.split(","), args.steps,
                                                  args.device, log, args.reference))
    return write_outputs(args, rows, markdown_table(rows))
