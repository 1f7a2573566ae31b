"""Static equilibrium of a body under gravity, loads and tools, with an implicit solver's assembly."""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.fem import assembly
from gfem_sim.state import Control, State

__all__ = ["below_rounding", "solve_static"]


def solve_static(solver, state: State, control: Control, tol: float = 1e-10, max_iterations: int = 50) -> dict:
    """Newton with a backtracking line search on Pi(x) = E(x) - x.(M g + f_ext) (E including
    the contact energy of `control`'s tools); moves `state`.

    Converged when the free-component force residual |M g + f_ext - f_int| is below tol times
    the force scale (the larger of the applied load and the internal forces: a tool pressing a
    body without gravity applies no load, yet forces balance), or when the Newton step has
    shrunk to rounding of the positions (1e-13 of the body size): for stiff bodies the
    residual cannot drop further, since a position rounding error dx already costs K dx of
    force. Returns {"iterations", "residual", "converged"}.
    """
    model = solver.model
    n, device = model.node_count, model.device
    free = ~model.constrained  # (n, 3): the components the solve moves
    m = model.mass_host[:, None]
    load = m * model.gravity + control.external_force.numpy()
    size = model.size

    def potential(x_np):
        solver.x_lin.assign(x_np)
        return solver.elastic_energy(solver.x_lin, control) - np.sum(x_np[free] * load[free])

    def assemble():
        solver._assemble(solver.x_lin, solver._zeros, 1.0, 0.0, control, solver._zeros, force_scale=1.0, inertia_scale=0.0)

    solver._use(state)
    saved_mode = solver.project_hessian
    if solver.line_search:
        solver.project_hessian = "auto"
    residual, it = np.inf, 0
    try:
        for it in range(1, max_iterations + 1):
            wp.copy(solver.x_lin, state.positions)
            solver._newton_direction(assemble)
            b = solver.b.numpy()[free]
            dx = solver.dv.numpy()
            solver.elastic_energy(solver.x_lin)  # elastic forces alone (no contact) set the scale
            scale = max(np.linalg.norm(load[free]), np.linalg.norm(solver.f_int.numpy()[free]), 1e-300)
            residual = np.linalg.norm(b) / scale
            if residual <= tol or np.abs(dx).max() <= 1e-13 * size:
                return {"iterations": it - 1, "residual": float(residual), "converged": True}
            x0 = state.positions.numpy()
            step = 1.0
            pi0 = potential(x0) if solver.line_search else 0.0
            if solver.line_search and not below_rounding(solver.b.numpy(), dx, pi0):
                for _ in range(30):
                    if potential(x0 + step * dx) <= pi0 + 1e-14 * abs(pi0):
                        break
                    step *= 0.5
            wp.launch(assembly.update_positions, dim=n, inputs=[solver.dv, step], outputs=[state.positions], device=device)
    finally:
        solver.project_hessian = saved_mode
    return {"iterations": it, "residual": float(residual), "converged": False}


def below_rounding(b: np.ndarray, dx: np.ndarray, potential: float) -> bool:
    """Whether the Newton step's predicted energy decrease (b . dx / 2, b = -gradient) is too small
    to be measured against the potential in float64: then a line search only sees rounding noise
    and would refuse a good step, so the full Newton step is taken."""
    return abs(float(np.sum(b * dx))) < 1e-11 * max(abs(potential), 1e-300)
