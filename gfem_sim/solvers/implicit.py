"""Backward Euler (eq. 3 / eq. 8) with Newton iterations and a pluggable linear solver.

    solver = SolverPCG(model, iterations=50)
    solver.step(state_0, state_1, control, dt); state_0, state_1 = state_1, state_0

`SolverImplicit` assembles (fem/assembly.py) and runs the Newton loop; its subclasses differ in
the linear solve (linalg/). With a device-only linear solver a step is captured once in a CUDA
graph on `cuda` and replayed; Newton's own stop test (`newton_tol`) then runs on the device too
(`wp.capture_while`, a conditional graph node), so iterating to convergence needs no host. `SolverDirect` iterates
Newton to convergence with a line search: it is the reference the others are measured against.
The Galerkin multigrid solver is in solvers/multigrid.py, statics in solvers/statics.py.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError
from gfem_sim.fem import assembly
from gfem_sim.fem.contact import predict_sticking
from gfem_sim.linalg import sparse as linalg
from gfem_sim.linalg.linear_solvers import DirectSolver, JacobiSolver, PCGSolver
from gfem_sim.solvers import statics
from gfem_sim.solvers.base import Solver
from gfem_sim.solvers.statics import below_rounding
from gfem_sim.state import Control, State

__all__ = ["SolverDirect", "SolverImplicit", "SolverJacobi", "SolverPCG"]


@wp.kernel
def _max_abs(v: wp.array(dtype=wp.vec3d), out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    wp.atomic_max(out, 0, wp.max(wp.max(wp.abs(v[i][0]), wp.abs(v[i][1])), wp.abs(v[i][2])))


@wp.kernel
def _newton_test(max_dv: wp.array(dtype=wp.float64), dt: wp.float64, tol: wp.float64, cap: int, ctl: wp.array(dtype=wp.int32)):
    """Count an iteration; go on (ctl[0] = 1) while max |dv| dt > tol and the cap allows."""
    ctl[1] = ctl[1] + 1
    ctl[0] = wp.where(max_dv[0] * dt > tol and ctl[1] < cap, 1, 0)


class SolverImplicit(Solver):
    """Backward Euler (eq. 3 / eq. 8) with `newton_iterations` Newton iterations per step.

    newton_tol: if set, iterate until max |dv| dt <= newton_tol x the body's size (at most
        `newton_iterations`); tested on the device when the linear solver is capturable (the
        step stays one graph), on the host otherwise.
    line_search: backtracking on the incremental potential (reference solves).
    project_hessian: True clamps element Hessians to SPD (every Newton direction descends, even
        under inversion); False uses the exact Hessian; "auto" (with line search only) tries the
        exact Hessian, for quadratic convergence, and falls back to the projected one when its
        direction does not descend.
    """

    name = "implicit"
    has_friction = True

    def __init__(
        self,
        model,
        linear_solver,
        newton_iterations: int = 1,
        newton_tol: float | None = None,
        line_search: bool = False,
        project_hessian: bool = True,
        use_graph: bool = True,
    ):
        if newton_iterations < 1:
            raise SolverError(f"newton_iterations is {newton_iterations}; it must be >= 1")
        if project_hessian == "auto" and not line_search:
            raise SolverError("project_hessian='auto' needs line_search=True (it checks descent on the host)")
        super().__init__(model, use_graph and linear_solver.capturable and not line_search)
        # Newton's stop test on the device: [0] loop flag, [1] iterations of the last step.
        self._newton_on_device = newton_tol is not None and linear_solver.capturable and not line_search
        self._newton_ctl = wp.zeros(2, dtype=wp.int32, device=model.device)
        self._newton_max = wp.zeros(1, dtype=wp.float64, device=model.device)
        self.linear = linear_solver
        self.newton_iterations = newton_iterations
        self.newton_tol = newton_tol
        self.line_search = line_search
        self.project_hessian = project_hessian
        self._project = project_hessian is not False
        n, device = model.node_count, model.device
        self.A = model.new_system_matrix()
        """System matrix of the last Newton iteration (BSR, 3x3 blocks)."""
        self.b = wp.zeros(n, dtype=wp.vec3d, device=device)
        """Right-hand side of the last linear solve [N s], (node_count,), vec3d."""
        self.dv = wp.zeros(n, dtype=wp.vec3d, device=device)
        """Solution of the last linear solve [m/s], (node_count,), vec3d."""
        self.x_lin = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.v_k = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.w = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.x_end = wp.zeros(n, dtype=wp.vec3d, device=device)

    def _step(self, state_in, state_out, control, dt):
        model, mat = self.model, self.model.material
        n, device = model.node_count, model.device
        # Fracture (Algorithm 1) and plastic flow on the start-of-step state; damage only grows.
        self._carry_state(state_in, state_out)
        self._fracture_and_flow(state_in.positions, state_out)
        friction = None
        if control.friction:  # slip is measured from the start of the step (kept for the wrench)
            wp.copy(self.step_start, state_in.positions)
            friction = (self.step_start, dt)
        wp.launch(assembly.begin_step, dim=n, inputs=[state_in.velocities, model.fixed, control.fixed_velocity], outputs=[self.v_k], device=device)
        if friction is not None:
            wp.launch(predict_sticking, dim=n, inputs=[state_in.positions, model.contact_area, model.fixed, control.tool_data,
                                                       control.tool_count, dt], outputs=[self.v_k], device=device)
        size = model.size
        self._reset_linear_counts()

        def newton_iteration(first: bool) -> None:
            wp.launch(
                assembly.linearization_point,
                dim=n,
                inputs=[state_in.positions, self.v_k, dt, mat.rayleigh_beta, int(first)],
                outputs=[self.x_lin, self.w, self.x_end],
                device=device,
            )
            self._newton_direction(
                lambda: self._assemble(
                    self.x_lin, self.w, dt * dt + dt * mat.rayleigh_beta, 1.0 + dt * mat.rayleigh_alpha,
                    control, state_in.velocities, force_scale=dt, inertia_scale=1.0, friction=friction,
                )
            )
            if self.line_search:
                self._line_search_velocity(state_in, control, dt)
            else:
                wp.launch(assembly.update_velocity, dim=n, inputs=[self.dv], outputs=[self.v_k], device=device)

        if self._newton_on_device:
            # The same iterations as the host loop below, the test max |dv| dt <= tol size in a
            # kernel: the first iteration, then more while the test fails and the cap allows.
            def tested_iteration(first: bool) -> None:
                newton_iteration(first)
                self._newton_max.zero_()
                wp.launch(_max_abs, dim=n, inputs=[self.dv], outputs=[self._newton_max], device=device)
                wp.launch(_newton_test, dim=1, inputs=[self._newton_max, dt, self.newton_tol * size, self.newton_iterations],
                          outputs=[self._newton_ctl], device=device)

            self._newton_ctl.zero_()
            tested_iteration(True)
            wp.capture_while(self._newton_ctl[:1], tested_iteration, first=False)  # the flag alone (see device_cg)
        else:
            for it in range(self.newton_iterations):
                newton_iteration(it == 0)
                self.last_newton_iterations = it + 1
                if self.newton_tol is not None:
                    if np.abs(self.dv.numpy()).max() * dt <= self.newton_tol * size:
                        break
        wp.launch(assembly.finish_step, dim=n, inputs=[state_in.positions, self.v_k, dt], outputs=[state_out.positions, state_out.velocities], device=device)

    def _reset_linear_counts(self) -> None:
        # A linear solver that iterates to a tolerance counts its iterations on the device
        # (`reset_counts` / `counts`): read after the step, never inside it.
        if hasattr(self.linear, "reset_counts"):
            self.linear.reset_counts()

    @property
    def last_linear_iterations(self) -> int | None:
        """Iterations of the last step's linear solves, summed over its Newton iterations, for a
        linear solver that iterates to a tolerance (multigrid `tolerance`); else None."""
        return self.linear.counts()[0] if hasattr(self.linear, "counts") else None

    @property
    def last_linear_converged(self) -> bool:
        """Whether every linear solve of the last step reached its tolerance."""
        return self.linear.counts()[1] if hasattr(self.linear, "counts") else True

    def _linear_solve(self) -> None:
        """self.dv = (approximately) A^-1 self.b."""
        self.dv.zero_()
        self.linear.prepare(self.A)
        self.linear.solve(self.A, self.b, self.dv)

    def _newton_direction(self, assemble) -> None:
        """Assemble and solve A dv = b; with project_hessian="auto", exact Hessian first."""
        self._project = self.project_hessian is not False
        if self.project_hessian == "auto":
            self._project = False
        assemble()
        self._linear_solve()
        if self.project_hessian == "auto":
            # b is minus the gradient of the potential: dv descends iff b . dv > 0.
            if not float(np.sum(self.b.numpy() * self.dv.numpy())) > 0.0:
                self._project = True
                assemble()
                self._linear_solve()

    def _assemble(self, x_lin, w, hessian_scale, mass_scale, control, v_t, force_scale, inertia_scale, x_contact=None,
                  friction=None):
        """A and b at the linearisation point x_lin (contact at x_contact, default x_lin); with
        `friction` = (start positions, dt) the tools' friction, at the iterate's end-of-step
        positions x_end (its Newton linearisation: friction has no K w term)."""
        model = self.model
        n, device = model.node_count, model.device
        self.A.values.zero_()
        self.f_int.zero_()
        self.kw.zero_()
        self.energy.zero_()
        wp.launch(assembly.add_mass, dim=n, inputs=[model.mass, model.diag_index, mass_scale], outputs=[self.A.values], device=device)
        self._evaluate(x_lin, w, hessian_scale, self.A.values)
        self._contact(x_lin if x_contact is None else x_contact, hessian_scale, self.A.values, control)
        self._friction(self.x_end if x_contact is None else x_contact, friction, self.A.values, control)
        wp.launch(
            assembly.build_rhs,
            dim=n,
            inputs=[model.mass, model.fixed, wp.vec3d(*model.gravity), control.external_force, self.f_int, self.kw,
                    v_t, self.v_k, force_scale, inertia_scale, mass_scale],
            outputs=[self.b],
            device=device,
        )

    def _after_replay(self) -> None:
        self.last_newton_iterations = self.newton_iterations

    @property
    def last_newton_iterations(self) -> int:
        """Newton iterations of the last step (read from the device where it counts them)."""
        if getattr(self, "_newton_on_device", False):
            return int(self._newton_ctl.numpy()[1])
        return self._newton_host

    @last_newton_iterations.setter
    def last_newton_iterations(self, value: int) -> None:
        self._newton_host = value

    def assemble_system(self, state: State, control: Control, dt: float) -> None:
        """A and b of a step of length dt [s] linearised at `state` (SPD-projected tangent), for
        the haptic local model (haptics/local_model.py), which solves with A afterwards."""
        mat = self.model.material
        self._use(state)
        self._project = True  # the PSD tangent: the same for every solver, and a restoring spring
        self._assemble(state.positions, self._zeros, dt * dt + dt * mat.rayleigh_beta, 1.0 + dt * mat.rayleigh_alpha,
                       control, state.velocities, force_scale=dt, inertia_scale=1.0, x_contact=state.positions,
                       friction=self.friction_reference(state))

    def solve_static(self, state: State, control: Control, tol: float = 1e-10, max_iterations: int = 50) -> dict:
        """Static equilibrium by Newton with a line search; moves `state` (solvers/statics.py).
        Frictionless: friction needs a step to measure slip over."""
        self._friction_step = None  # `state` is no longer the last step's output
        return statics.solve_static(self, state, control, tol, max_iterations)

    def _refined_solve(self, rounds: int) -> None:
        """self.dv = A^-1 self.b by `rounds` of iterative refinement with the linear solver."""
        if not hasattr(self, "_r"):
            self._r = wp.zeros_like(self.b)
            self._ddv = wp.zeros_like(self.b)
        self.dv.zero_()
        for _ in range(rounds):
            linalg.residual(self.A, self.b, self.dv, self._r)
            self._ddv.zero_()
            self.linear.solve(self.A, self._r, self._ddv)
            wp.launch(assembly.update_velocity, dim=self.model.node_count, inputs=[self._ddv], outputs=[self.dv], device=self.model.device)


    # -- reference: line search on the incremental potential ----------------------------------
    def _incremental_potential(self, state_in, control, dt, v: np.ndarray) -> float:
        """Phi(v) = 1/2 (v - v_t)^T M (v - v_t) + dt alpha/2 v^T M v + E(x_t + dt v) - dt v.(M g + f_ext)."""
        model = self.model
        m = model.mass_host[:, None]
        v_t = state_in.velocities.numpy()
        x = state_in.positions.numpy() + dt * v
        self._trial.assign(x)
        external = m * model.gravity + control.external_force.numpy()
        dv = v - v_t
        return (
            0.5 * np.sum(m * dv * dv)
            + 0.5 * dt * model.material.rayleigh_alpha * np.sum(m * v * v)
            + self.elastic_energy(self._trial, control, step=(state_in.positions, dt) if control.friction else None)
            - dt * np.sum(v * external)
        )

    def _line_search_velocity(self, state_in, control, dt):
        if not hasattr(self, "_trial"):
            self._trial = wp.zeros_like(self.x_lin)
        v = self.v_k.numpy()
        dv = self.dv.numpy()
        phi0 = self._incremental_potential(state_in, control, dt, v)
        step = 1.0
        if not below_rounding(self.b.numpy(), dv, phi0):
            for _ in range(30):
                if self._incremental_potential(state_in, control, dt, v + step * dv) <= phi0 + 1e-12 * abs(phi0):
                    break
                step *= 0.5
        self.dv.assign(step * dv)
        self.v_k.assign(v + step * dv)


class SolverDirect(SolverImplicit):
    """Ground truth: Newton to convergence with a sparse direct solve and a line search."""

    name = "direct"

    def __init__(self, model, newton_iterations: int = 50, newton_tol: float = 1e-10, line_search: bool = True,
                 project_hessian="auto", **kwargs):
        super().__init__(model, DirectSolver(), newton_iterations=newton_iterations, newton_tol=newton_tol,
                         line_search=line_search, project_hessian=project_hessian, **kwargs)


class SolverPCG(SolverImplicit):
    """Block-Jacobi PCG at a fixed iteration count (or to `tol`)."""

    name = "pcg"

    def __init__(self, model, iterations: int = 50, tol: float | None = None, **kwargs):
        super().__init__(model, PCGSolver(model, maxiter=iterations, tol=tol), **kwargs)


class SolverJacobi(SolverImplicit):
    """Damped block-Jacobi sweeps only (no coarse levels): the smoother as a solver."""

    name = "jacobi"

    def __init__(self, model, sweeps: int = 20, **kwargs):
        super().__init__(model, JacobiSolver(model, sweeps=sweeps), **kwargs)


