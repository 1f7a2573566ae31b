"""Trajectories of named solver configurations against the converged reference, on one scenario.

A `Scenario` is a scene ready to be stepped N times from rest (with the block's tool pressed in
at a constant speed); `run_trajectory` steps any object with `step(state_in, state_out, control,
dt)` through it; `trajectory_errors` compares two trajectories. `solver: auto` calibrates with
these, and `gfem bench tradeoff` charts them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
import time

import numpy as np
import warp as wp

from gfem_sim.errors import GfemError
from gfem_sim.indentation import indentation_tool
from gfem_sim.scene import load_scene, solver_from_config
from gfem_sim.solvers.explicit import critical_time_step
from gfem_sim.state import State

__all__ = ["CONFIGS", "Config", "MAX_SPEED", "REFERENCE", "SCENE_METRICS", "SOLVER_FAILURES", "Scenario", "build_scenario",
           "explicit_substeps", "make_solver", "run_trajectory", "trajectory_errors"]

REFERENCE = "direct"
"""The configuration every other one is measured against."""

SOLVER_FAILURES = (GfemError, ArithmeticError, np.linalg.LinAlgError, RuntimeError)
"""Exceptions that mean "the method failed" (not a bug in the caller): solver errors, arithmetic
on non-finite values, singular factorisations (scipy's splu raises RuntimeError)."""


@dataclass(frozen=True)
class Config:
    """One series point: a label for the chart, its family (colour), and what to build."""

    label: str
    family: str
    solver: dict
    """A scene `solver:` mapping; {"name": "explicit", "substeps": "auto"} picks stable substeps.
    (The app's benches add configurations of peers, e.g. {"name": "newton_vbd", ...}.)"""


def _mg(label, **options) -> Config:
    return Config(label, "multigrid", {"name": "multigrid", "grid": "50/all", "preset": "paper", "newton_iterations": 1, **options})


CONFIGS = {
    "direct": Config("reference (Newton + direct)", "direct", {"name": "direct"}),
    # The paper's setting (sec. 4.1): l1-Jacobi x3, 20 coarse CG iterations, 1 cycle, 1 Newton.
    "mg": _mg("MG 50/all (paper)"),
    "mg_50_1000": _mg("MG 50/1000/all", grid="50/1000/all"),
    "mg_deep": _mg("MG 10/50/250/all", grid="10/50/250/all"),
    "mg_vcycle": _mg("MG V-cycle 2+2", preset="vcycle"),
    "mg_jacobi1": _mg("MG Jacobi x1", pre_sweeps=1),
    "mg_jacobi10": _mg("MG Jacobi x10", pre_sweeps=10),
    "mg_chebyshev4": _mg("MG Chebyshev x4", smoother="chebyshev", pre_sweeps=4),
    "mg_gs2": _mg("MG Gauss-Seidel x2", smoother="gauss_seidel", pre_sweeps=2),
    "mg_coarse5": _mg("MG CG x5", coarse_iterations=5),
    "mg_coarse100": _mg("MG CG x100", coarse_iterations=100),
    # The paper's heavier variant (sec. 4.1: 30 fine and 200 coarse iterations, 11 % volume error).
    "mg_heavy": _mg("MG Jacobi x30, CG x200", pre_sweeps=30, coarse_iterations=200),
    "mg_cycles2": _mg("MG 2 cycles", cycles=2),
    "mg_cycles4": _mg("MG 4 cycles", cycles=4),
    "mg_newton2": _mg("MG 2 Newton", newton_iterations=2),
    "mg_cycles4_newton3": _mg("MG 4 cycles, 3 Newton", cycles=4, newton_iterations=3),
    "mg_cycles4_cg200": _mg("MG 4 cycles, CG x200", cycles=4, coarse_iterations=200),
    # An exact coarse solve (dense Cholesky of the coarsest level, on the device).
    "mg_cholesky": _mg("MG coarse Cholesky", coarse_solver="cholesky"),
    "mg_cycles4_cholesky": _mg("MG 4 cycles, coarse Cholesky", cycles=4, coarse_solver="cholesky"),
    # For accuracy: CG preconditioned by one symmetric V-cycle per iteration (Chebyshev x4 before
    # and after, exact coarse solve), iterated to a relative residual; 1 Newton iteration unless
    # named (then Newton to max |dv| dt <= 1e-6 of the body's size, at most 20 iterations).
    "mg_pcg2": _mg("MG-PCG to 1e-2", preset="pcg", tolerance=1e-2),
    "mg_pcg4": _mg("MG-PCG to 1e-4", preset="pcg", tolerance=1e-4),
    "mg_pcg6": _mg("MG-PCG to 1e-6", preset="pcg", tolerance=1e-6),
    "mg_pcg6_jacobi": _mg("MG-PCG to 1e-6, l1-Jacobi x4", preset="pcg", tolerance=1e-6, smoother="jacobi"),
    "mg_pcg6_chebyshev2": _mg("MG-PCG to 1e-6, Chebyshev x2", preset="pcg", tolerance=1e-6, pre_sweeps=2, post_sweeps=2),
    "mg_pcg6_coarse_cg": _mg("MG-PCG to 1e-6, coarse CG x20", preset="pcg", tolerance=1e-6, coarse_solver="cg"),
    "mg_pcg6_newton": _mg("MG-PCG to 1e-6, Newton to 1e-6", preset="pcg", tolerance=1e-6, newton_iterations=20, newton_tol=1e-6),
    # The scenes' default (preset accurate): MG-PCG to 1e-2, Newton to 1e-5, at most 10.
    "mg_accurate": _mg("MG-PCG default (to 1e-2, Newton to 1e-5)", preset="accurate", newton_iterations=10, newton_tol=1e-5),
    "mg_pcg4_newton3": _mg("MG-PCG to 1e-4, Newton to 1e-3", preset="pcg", tolerance=1e-4, newton_iterations=10, newton_tol=1e-3),
    "mg_pcg4_newton4": _mg("MG-PCG to 1e-4, Newton to 1e-4", preset="pcg", tolerance=1e-4, newton_iterations=10, newton_tol=1e-4),
    # The converged solve on the device, for meshes where the host LU of `direct` is too slow.
    "mg_pcg_converged": _mg("MG-PCG to 1e-10, Newton to 1e-10", preset="pcg", tolerance=1e-10, max_iterations=1000,
                            newton_iterations=30, newton_tol=1e-10),
    "pcg10": Config("PCG x10", "pcg", {"name": "pcg", "iterations": 10, "newton_iterations": 1}),
    "pcg50": Config("PCG x50", "pcg", {"name": "pcg", "iterations": 50, "newton_iterations": 1}),
    "pcg200": Config("PCG x200", "pcg", {"name": "pcg", "iterations": 200, "newton_iterations": 1}),
    # Separates the linear solve's error from one Newton iteration's (contact is nonlinear).
    "pcg50_newton3": Config("PCG x50, 3 Newton", "pcg", {"name": "pcg", "iterations": 50, "newton_iterations": 3}),
    "jacobi20": Config("Jacobi x20", "jacobi", {"name": "jacobi", "sweeps": 20, "newton_iterations": 1}),
    "jacobi100": Config("Jacobi x100", "jacobi", {"name": "jacobi", "sweeps": 100, "newton_iterations": 1}),
    "explicit": Config("explicit (stable substeps)", "explicit", {"name": "explicit", "substeps": "auto"}),
}
"""Configuration name -> Config. `direct` is the reference every other one is measured against."""

MAX_SPEED = 50.0
"""[m/s] a node faster than this has blown up (the stability map's and Simulation's threshold)."""

SCENE_METRICS = {"hanging_sphere": "volume_change", "cantilever": "tip_deflection", "block": "contact_force"}
"""Scene -> its end-of-run metric; other scenes use the volume change."""


@dataclass
class Scenario:
    """A scene ready to be stepped N times: model, dt, the tool script (block), the metric."""

    scene: object
    model: object
    dt: float
    steps: int
    metric: str
    tool: object = None
    """contact.Tool with its tip at the rest surface (block); pressed `depth` in over the run."""
    depth: float = 0.0
    """[m] the tool's final depth below the rest surface."""

    def tools_at(self, k: int) -> list:
        """The tool at the end of step k (1..steps): backward Euler's end-of-step pose; the
        tool descends at a constant speed, depth / (steps dt)."""
        if self.tool is None:
            return self.scene.tools_at(k * self.dt)  # the scene's own scripted tools, if any
        return [replace(self.tool, position=self.tool.position - np.array([0.0, 0.0, self.depth * k / self.steps]))]


def build_scenario(scene_name: str, resolution, device, steps: int, dt: float | None = None, depth: float = 0.003,
                   tool_radius: float = 0.01) -> Scenario:
    """The scene at `resolution` on `device`, N = `steps` steps of `dt` [s] (None: the scene's).

    block: a sphere of `tool_radius` [m] over the middle of the top face, pressed `depth` [m]
    in at a constant speed over the run (Hertz's set-up, indentation.indentation_tool)."""
    scene = load_scene(scene_name, resolution=resolution)
    model = scene.build_model(device=device)
    metric = SCENE_METRICS.get(scene.name, "volume_change")
    tool = indentation_tool(scene, "sphere", tool_radius, 0.0) if metric == "contact_force" else None
    return Scenario(scene, model, scene.dt if dt is None else float(dt), int(steps), metric, tool, depth if tool else 0.0)


def explicit_substeps(scenario: Scenario, safety: float = 0.5) -> int:
    """Substeps per outer step for symplectic Euler to be stable: ceil(dt / (safety dt_stable)).

    dt_stable combines the elastic CFL limit (`critical_time_step`, ~2 / omega_elastic) with the
    tool's penalty springs, k_i = kappa A_i on a node of mass m_i (2 / omega_contact =
    2 sqrt(m_i / k_i), the stiffest node): 1 / dt_stable^2 = 1 / dt_crit^2 + 1 / dt_contact^2,
    since the two frequencies add in quadrature for springs in parallel."""
    model = scenario.model
    inv_sq = critical_time_step(model.mesh, model.material) ** -2
    if scenario.tool is not None:
        k_over_m = scenario.tool.stiffness * model.contact_area.numpy() / model.mass_host
        inv_sq += (float(k_over_m[~model.fixed_mask].max()) / 4.0)  # (2 / omega)^-2 = omega^2 / 4
    return int(math.ceil(scenario.dt * math.sqrt(inv_sq) / safety))


def make_solver(config: Config, scenario: Scenario):
    """The solver a configuration names, built on the scenario's model (explicit: stable substeps)."""
    cfg = dict(config.solver)
    if cfg["name"] == "explicit" and cfg.get("substeps") == "auto":
        cfg["substeps"] = explicit_substeps(scenario)
    return solver_from_config(cfg, scenario.model)


def run_trajectory(scenario: Scenario, stepper) -> dict:
    """Step `stepper` N times from rest. Returns {"positions": list of (n, 3) arrays [m], one per
    completed step, "times_ms": step times, "failure": None or its name, "state": the last state,
    "control": the control (with the last tool pose)}."""
    model = scenario.model
    a, b = State(model), State(model)
    control = scenario.scene.make_control(model)
    positions, times, failure = [], [], None
    with np.errstate(all="ignore"):
        for k in range(1, scenario.steps + 1):
            control.set_tools(scenario.tools_at(k), previous=scenario.tools_at(k - 1))
            try:
                wp.synchronize_device(model.device)
                t = time.perf_counter()
                stepper.step(a, b, control, scenario.dt)
                wp.synchronize_device(model.device)
                times.append(1e3 * (time.perf_counter() - t))
            except SOLVER_FAILURES as exc:
                failure = f"raised {type(exc).__name__}"
                break
            a, b = b, a
            x, v = a.numpy()
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
                failure = "non-finite"
                break
            if float(np.sqrt((v * v).sum(axis=1).max())) > MAX_SPEED:
                failure = "speed"
                break
            positions.append(x.copy())  # (on cpu numpy() is a view)
    return {"positions": positions, "times_ms": times, "failure": failure, "state": a, "control": control}


def trajectory_errors(positions, reference, rest: np.ndarray, scale: str = "step") -> np.ndarray:
    """e_k = max_i |x_k,i - x_ref_k,i| / D for each step k (dimensionless).

    scale "step": D = max_i |x_ref_k,i - X_i|, the reference's displacement at that step (the
    headline; early steps, where the reference has moved g dt^2 or less, weigh as much as late
    ones); "run": D = the largest displacement over the whole reference run."""
    diff = np.array([float(np.linalg.norm(x - r, axis=1).max()) for x, r in zip(positions, reference)])
    disp = np.array([float(np.linalg.norm(r - rest, axis=1).max()) for r in reference[: len(diff)]])
    if scale == "run":
        disp = np.full_like(disp, float(np.max([np.linalg.norm(r - rest, axis=1).max() for r in reference])))
    return diff / np.maximum(disp, 1e-300)
