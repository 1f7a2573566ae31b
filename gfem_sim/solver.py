"""Time integrators: backward Euler with Newton iterations and a pluggable linear solver.

    solver = SolverGalerkinMG(model, grid="50/all")
    solver.step(state_0, state_1, control, dt); state_0, state_1 = state_1, state_0

All solvers share `SolverImplicit`: the same assembly (assembly.py), the same Newton loop; they
differ in the linear solve (multigrid.py, linear_solvers.py). With a fixed number of Newton
iterations and a device-only linear solver, a step is captured once in a CUDA graph on `cuda`
and replayed (launch overhead dominates at these sizes). `SolverDirect` iterates Newton to
convergence with a line search: it is the reference the others are measured against.
"""

from __future__ import annotations

import logging

import numpy as np
import warp as wp

from . import assembly
from .attachments import accumulate_attachments
from .contact import accumulate_contact, contact_wrench
from .elasticity import evaluate_elements
from .errors import SolverError
from .hierarchy import build_hierarchy, rebuild_for_damage
from .host_copy import HostCopies
from . import linalg
from .linalg import count_nonzero
from .linear_solvers import DirectSolver, FlexibleCG, JacobiSolver, PCGSolver
from .multigrid import PRESETS, GalerkinMultigrid, MultigridOptions
from .smoothers import make_smoother
from .state import Control, State

_log = logging.getLogger("gfem")

__all__ = [
    "SOLVERS",
    "SolverDirect",
    "SolverGalerkinMG",
    "SolverImplicit",
    "SolverJacobi",
    "SolverPCG",
    "make_solver",
]


class SolverImplicit:
    """Backward Euler (eq. 3 / eq. 8) with `newton_iterations` Newton iterations per step.

    newton_tol: if set, iterate until max |dv| dt <= newton_tol [m] (at most `newton_iterations`);
        this needs the host, so such steps are not graph-captured.
    line_search: backtracking on the incremental potential (reference solves).
    project_hessian: True clamps element Hessians to SPD (every Newton direction descends, even
        under inversion); False uses the exact Hessian; "auto" (with line search only) tries the
        exact Hessian, for quadratic convergence, and falls back to the projected one when its
        direction does not descend.
    """

    name = "implicit"

    def __init__(
        self,
        model,
        linear_solver,
        newton_iterations: int = 1,
        newton_tol: float | None = None,
        line_search: bool = False,
        project_hessian: bool = True,
        use_cuda_graph: bool = True,
    ):
        if newton_iterations < 1:
            raise SolverError(f"newton_iterations is {newton_iterations}; it must be >= 1")
        self.model = model
        self.linear = linear_solver
        self.newton_iterations = newton_iterations
        self.newton_tol = newton_tol
        self.line_search = line_search
        if project_hessian == "auto" and not line_search:
            raise SolverError("project_hessian='auto' needs line_search=True (it checks descent on the host)")
        self.project_hessian = project_hessian
        self._project = project_hessian is not False
        n, device = model.node_count, model.device
        self.A = model.new_system_matrix()
        """System matrix of the last Newton iteration (BSR, 3x3 blocks)."""
        self.b = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.dv = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.f_int = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.kw = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.energy = wp.zeros(1, dtype=wp.float64, device=device)
        self.host = HostCopies(device)
        """Pinned buffers for the host reads of the wrench and the local contact model."""
        self.x_lin = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.v_k = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.w = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.x_end = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._no_blocks = wp.zeros(0, dtype=wp.mat33d, device=device)
        self._damage = wp.zeros(model.edge_count, dtype=wp.int32, device=device)  # until a step sets it
        self.fracture = model.fracture
        self._zeros = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.use_cuda_graph = bool(use_cuda_graph and device.is_cuda and linear_solver.capturable and newton_tol is None and not line_search)
        self._graphs = {}
        self._graphs_pending = set()  # graph keys seen once, captured at their next use
        self.last_newton_iterations = 0

    # -- one step --------------------------------------------------------------------------------
    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        """Advance state_in by dt [s] into state_out."""
        if not dt > 0.0:
            raise SolverError(f"dt is {dt} s; it must be > 0")
        state_out.damage_version = state_in.damage_version  # host-side bookkeeping, outside any graph
        if self.use_cuda_graph:
            key = (state_in.positions.ptr, state_out.positions.ptr, id(control), control.tool_count, control.spring_count > 0, float(dt))
            graph = self._graphs.get(key)
            if graph is None:
                # Warp's default module loading: on drivers >= CUDA 12.3 a module loads when first
                # launched, even mid-capture. force_module_load=True would compile every module
                # the process declares first: with newton imported (the VBD peer) that is
                # hundreds, minutes of compilation (seen on the H100: the sweep stalled there).
                with wp.ScopedCapture(device=self.model.device) as capture:
                    self._step(state_in, state_out, control, dt)
                graph = self._graphs[key] = capture.graph
            wp.capture_launch(graph)
            self.last_newton_iterations = self.newton_iterations
            return
        self._step(state_in, state_out, control, dt)

    def _step(self, state_in, state_out, control, dt):
        model, mat = self.model, self.model.material
        n, device = model.node_count, model.device
        # Fracture pass (Algorithm 1) on the start-of-step state; damage only grows.
        wp.copy(state_out.damage, state_in.damage)
        wp.copy(state_out.cut_parameter, state_in.cut_parameter)
        if self.fracture is not None:
            self.fracture.apply(state_in.positions, state_out.damage)
        if model.plasticity is not None:  # plastic flow on the same start-of-step state
            model.plasticity.apply(state_in.positions, state_out.damage)
        self._damage = state_out.damage
        wp.launch(assembly.begin_step, dim=n, inputs=[state_in.velocities, model.fixed, control.fixed_velocity], outputs=[self.v_k], device=device)
        size = _body_size(model)
        for it in range(self.newton_iterations):
            wp.launch(
                assembly.linearization_point,
                dim=n,
                inputs=[state_in.positions, self.v_k, dt, mat.rayleigh_beta, int(it == 0)],
                outputs=[self.x_lin, self.w, self.x_end],
                device=device,
            )
            self._newton_direction(
                lambda: self._assemble(
                    self.x_lin, self.w, dt * dt + dt * mat.rayleigh_beta, 1.0 + dt * mat.rayleigh_alpha,
                    control, state_in.velocities, force_scale=dt, inertia_scale=1.0,
                )
            )
            if self.line_search:
                self._line_search_velocity(state_in, control, dt)
            else:
                wp.launch(assembly.update_velocity, dim=n, inputs=[self.dv], outputs=[self.v_k], device=device)
            self.last_newton_iterations = it + 1
            if self.newton_tol is not None:
                if np.abs(self.dv.numpy()).max() * dt <= self.newton_tol * size:
                    break
        wp.launch(assembly.finish_step, dim=n, inputs=[state_in.positions, self.v_k, dt], outputs=[state_out.positions, state_out.velocities], device=device)

    def _newton_direction(self, assemble) -> None:
        """Assemble and solve A dv = b; with project_hessian="auto", exact Hessian first."""
        self._project = self.project_hessian is not False
        if self.project_hessian == "auto":
            self._project = False
        assemble()
        self.dv.zero_()
        self.linear.prepare(self.A)
        self.linear.solve(self.A, self.b, self.dv)
        if self.project_hessian == "auto":
            # b is minus the gradient of the potential: dv descends iff b . dv > 0.
            if not float(np.sum(self.b.numpy() * self.dv.numpy())) > 0.0:
                self._project = True
                assemble()
                self.dv.zero_()
                self.linear.prepare(self.A)
                self.linear.solve(self.A, self.b, self.dv)

    def _assemble(self, x_lin, w, hessian_scale, mass_scale, control, v_t, force_scale, inertia_scale, x_contact=None):
        """A and b at the linearisation point x_lin (contact at x_contact, default x_lin)."""
        model = self.model
        n, device = model.node_count, model.device
        self.A.values.zero_()
        self.f_int.zero_()
        self.kw.zero_()
        self.energy.zero_()
        wp.launch(assembly.add_mass, dim=n, inputs=[model.mass, model.diag_index, mass_scale], outputs=[self.A.values], device=device)
        self._evaluate(x_lin, w, hessian_scale, self.A.values)
        self._contact(x_lin if x_contact is None else x_contact, hessian_scale, self.A.values, control)
        wp.launch(
            assembly.build_rhs,
            dim=n,
            inputs=[model.mass, model.fixed, wp.vec3d(*model.gravity), control.external_force, self.f_int, self.kw,
                    v_t, self.v_k, force_scale, inertia_scale, mass_scale],
            outputs=[self.b],
            device=device,
        )

    def _contact(self, x, hessian_scale, blocks, control) -> None:
        """Contact energy, force and stiffness of `control`'s tools and springs (anchors, grab) at
        x (linearised there, so their K w term vanishes: w = 0)."""
        model = self.model
        if control is None:
            return
        if control.tool_count:
            wp.launch(
                accumulate_contact,
                dim=model.node_count,
                inputs=[x, self._zeros, model.contact_area, model.fixed, model.diag_index, control.tool_data, control.tool_count,
                        int(self._project), hessian_scale],
                outputs=[self.energy, self.f_int, self.kw, blocks],
                device=model.device,
            )
        if control.spring_count:
            wp.launch(
                accumulate_attachments,
                dim=control.spring_node.shape[0],
                inputs=[x, control.spring_node, control.spring_target, control.spring_stiffness, control.spring_count_device,
                        model.fixed, model.diag_index, hessian_scale],
                outputs=[self.energy, self.f_int, blocks],
                device=model.device,
            )

    def _evaluate(self, x, w, hessian_scale, blocks, damage=None, control=None):
        """Elastic (and, with a control holding tools, contact) energy, force, K w and K blocks."""
        model = self.model
        damage = self._damage if damage is None else damage
        wp.launch(
            evaluate_elements,
            dim=model.tet_count,
            inputs=[x, w, model.tets, model.dm_inv, model.rest_volume, model.mu, model.lam,
                    model.material.model_id, int(self._project), hessian_scale,
                    model.tet_block_index, model.fixed, model.tet_edges, damage,
                    model.edge_inv_len2, model.edge_stiffness],
            outputs=[self.energy, self.f_int, self.kw, blocks],
            device=model.device,
        )
        self._contact(x, hessian_scale, blocks, control)

    def contact_wrench(self, state: State, control: Control, node_forces: bool = True):
        """Wrench on each tool at `state` [N], [N m]: (force (k, 3), torque (k, 3)) in the world
        frame, torque about each tool's origin, and the contact force on every node (n, 3); with
        node_forces=False None instead of the latter (one host read of 2k vectors, not n)."""
        model = self.model
        n = control.tool_count
        k = max(n, 1)
        wrench = wp.zeros(2 * k, dtype=wp.vec3d, device=model.device)  # force of each tool, then torque
        node_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        wp.launch(
            contact_wrench,
            dim=model.node_count,
            inputs=[state.positions, model.contact_area, model.fixed, control.tool_data, control.tool_count],
            outputs=[wrench[:k], wrench[k:], node_force],
            device=model.device,
        )
        host = self.host.to_host("wrench", wrench)
        force, torque = host[:n].copy(), host[k:k + n].copy()
        node_force = node_force.numpy() if node_forces else None
        if control.grab is not None and n:  # the brush's springs pull on tool 0: k (x - target)
            nodes, targets, k = control.grab
            pull = k[:, None] * (self.host.to_host("positions", state.positions)[nodes] - targets)
            force[0] += pull.sum(axis=0)
            torque[0] += np.cross(targets - control.tools[0].position, pull).sum(axis=0)
            if node_forces:
                np.add.at(node_force, nodes, -pull)
        return force, torque, node_force

    #: Default `contact_stiffness` method of this solver class.
    contact_method = "pcg"
    #: Defaults of the "pcg" method. Each solve stops when its relative residual is below
    #: `contact_tol` and the stiffness's estimated error (energy-norm test, see
    #: `_contact_solves`) below `contact_stiffness_tol` of |K|, with `contact_energy_safety` the
    #: factor by which r.B r is taken to underestimate the energy error (4.5 to 7 measured at
    #: 35k tets), in at most `contact_max_iterations` iterations. The V-cycle preconditioner
    #: runs `contact_sweeps` sweeps of its own `contact_smoother` before and after the coarse
    #: correction and `contact_coarse_iterations` CG iterations on the coarsest level; warm
    #: starts use the solutions of `contact_history` previous calls.
    #: Measured on the block scene (35k tets, sphere 1.5 mm in, cold start, to a residual of
    #: 3e-3): Chebyshev x4 needs 7-10 iterations per solve, l1-Jacobi x2 (the paper's smoother)
    #: 25-33 and twice the time, symmetric Gauss-Seidel x1 10-13; deeper or finer hierarchies
    #: gain less than a better smoother; more than 5 coarse iterations buy nothing. A residual
    #: test alone does not bound K's error: warm-started solves at 3e-3 left up to 1.5 % (the
    #: error sits in smooth modes, where residuals are small), and the amplification (contact
    #: penalty over tissue stiffness, ~30 here) grows as the mesh is refined; with the energy
    #: test the measured error was below 1e-3 at 5k and 35k tets.
    contact_tol = 1e-2
    contact_stiffness_tol = 1e-3
    contact_energy_safety = 10.0
    contact_max_iterations = 100
    contact_smoother = "chebyshev"
    contact_sweeps = 4
    contact_coarse_iterations = 5
    contact_history = 2

    def contact_stiffness(self, state: State, control: Control, dt: float, tool: int = 0, method: str | None = None,
                          refinements: int = 32, tol: float | None = None, max_iterations: int | None = None,
                          warm_start: bool = True, stiffness_tol: float | None = None):
        """The local contact model of `tool` at `state` for the haptic loop (haptics.py).

        Returns a LocalContactModel: the wrench on the tool and its derivative with respect to the
        tool's translation, including the tissue's response over one step: moving the tool by dp
        pushes the contact nodes by K_c dp, the tissue answers with dx = dt^2 A^-1 K_c dp (A the
        step's system matrix, assembled at `state`), and the force changes by -sum K_c (dp - dx).
        Three linear solves with right-hand sides b_a = K_c e_a, by `method` (default: the
        class's `contact_method`: "pcg"; "direct" for SolverDirect, the reference):

        "pcg"     flexible CG on the device (`linear_solvers.FlexibleCG`) preconditioned by one
                  symmetric V-cycle of this solver's Galerkin multigrid with a Chebyshev smoother
                  (`GalerkinMultigrid.precondition`; solvers without a multigrid build a "50/all"
                  hierarchy once). Each solve runs until its relative residual |b - A x| / |b|
                  is below `tol` (default `contact_tol`) and, for the three force solves, the
                  estimated error of K below `stiffness_tol` |K| (default
                  `contact_stiffness_tol`; inf: the residual test alone), in at most
                  `max_iterations` (default `contact_max_iterations`) iterations. With
                  `warm_start` the solves start from the best combination (a Galerkin
                  projection) of the solutions of this tool's last `contact_history` calls: the
                  tissue's response changes little between steps. K is formed variationally,
                  K_ba = -sum K_c + dt^2 (b_b.x_a + x_b.r_a) with r the residuals, so its error
                  is quadratic in the solves' errors, -dt^2 e_b.A e_a (e = A^-1 b - x): that is
                  what the energy test bounds. The torque stiffness is a different set of
                  functionals g_c.x_a, so for tools with a torque response (not a sphere, whose
                  contact forces all pass through its centre) three more solves A y_c = g_c (to
                  the residual test) make it variational too.
        "direct"  sparse LU of A on the host (exact; seconds per call at 35k tets).
        "refine"  `refinements` rounds of iterative refinement with this solver's own linear
                  solver (x += B (b - A x)); the multigrid converges slowly on the stiff contact
                  rows: 32 rounds leave about 20 % error (tests/test_contact.py).

        Without nodes in contact the stiffness is zero and nothing is assembled or solved.
        Every call leaves `self.contact_stiffness_info`: {"method", "active_nodes",
        "iterations" and "residuals" (relative) of the three force solves, "torque_iterations"
        and "torque_residuals" of the torque solves (empty when none ran),
        "stiffness_error_estimate" (pcg: the energy test's estimate of |K - K_exact| / |K|),
        "converged", "warm_start" (whether the pcg solves started from previous solutions)};
        residuals and estimates are None where not measured ("direct", "refine"). A pcg solve
        that reaches its iteration cap or breaks down still returns the model, with "converged"
        False and a warning in the "gfem" log: check it where a stiffness must be trusted.
        """
        from .contact import contact_node_stiffness
        from .haptics import LocalContactModel

        model = self.model
        n, device = model.node_count, model.device
        method = self.contact_method if method is None else method
        if method not in ("pcg", "direct", "refine"):
            raise SolverError(f"contact_stiffness method is {method!r}; allowed: pcg, direct, refine")
        if not 0 <= tool < control.tool_count:
            raise SolverError(f"tool {tool} is not among the {control.tool_count} tools of this control")
        force, torque, _ = self.contact_wrench(state, control, node_forces=False)
        Kc = wp.zeros(n, dtype=wp.mat33d, device=device)
        points = wp.zeros(n, dtype=wp.vec3d, device=device)
        wp.launch(contact_node_stiffness, dim=n, inputs=[state.positions, model.contact_area, model.fixed, control.tool_data, tool],
                  outputs=[Kc, points], device=device)
        Kc_np = self.host.to_host("Kc", Kc)  # pinned buffers, rewritten at the next call
        points_np = self.host.to_host("points", points)
        if control.grab is not None and tool == 0:  # grabbed nodes: d(spring force)/d(tool motion) = k I
            nodes, targets, k = control.grab
            np.add.at(Kc_np, nodes, k[:, None, None] * np.eye(3))
            points_np[nodes] = targets
        active = np.flatnonzero(np.abs(Kc_np).reshape(n, -1).max(axis=1) > 0.0)
        p = control.tools[tool].position
        K = np.zeros((3, 3))
        Kt = np.zeros((3, 3))
        info = {"method": method, "active_nodes": int(active.size), "iterations": [0, 0, 0], "residuals": [None, None, None],
                "torque_iterations": [], "torque_residuals": [], "stiffness_error_estimate": None, "converged": True,
                "warm_start": False}
        if not active.size:
            self._contact_warm.pop((tool, "force"), None)  # out of contact: the next contact starts afresh
            self._contact_warm.pop((tool, "torque"), None)
            self.contact_stiffness_info = info
            return LocalContactModel(position=np.array(p, float), force=force[tool], torque=torque[tool], stiffness=K, torque_stiffness=Kt)
        mat = model.material
        self._damage = state.damage
        self._project = True  # the PSD tangent: the same for every solver, and a restoring spring
        self._assemble(state.positions, self._zeros, dt * dt + dt * mat.rayleigh_beta, 1.0 + dt * mat.rayleigh_alpha,
                       control, state.velocities, force_scale=dt, inertia_scale=1.0)
        free = (~model.constrained).astype(np.float64)
        pushes = [Kc_np[:, :, a] * free for a in range(3)]  # force on each node per unit tool motion along a
        lever = points_np[active] - p
        if method == "pcg":
            stiffness_tol = self.contact_stiffness_tol if stiffness_tol is None else stiffness_tol
            stiffness_tol = np.inf if stiffness_tol is None else float(stiffness_tol)
            K, Kt = self._contact_stiffness_pcg(Kc_np, active, lever, pushes, free, dt, tool, info, tol, max_iterations, warm_start,
                                                stiffness_tol)
        else:
            if method == "direct":
                linear = DirectSolver()
                linear.prepare(self.A)
            else:
                self.linear.prepare(self.A)
                info["iterations"] = [refinements] * 3
                info["converged"] = None  # not measured
            for a in range(3):
                self.host.to_device(self.b, pushes[a])
                if method == "direct":
                    linear.solve(self.A, self.b, self.dv)
                else:
                    self._refined_solve(refinements)
                relative = np.eye(3)[a] - dt * dt * self.dv.numpy()[active]  # dp - dx per node
                node_df = np.einsum("nij,nj->ni", Kc_np[active], relative)
                K[:, a] = -node_df.sum(axis=0)
                Kt[:, a] = -np.cross(lever, node_df).sum(axis=0)
        self.contact_stiffness_info = info
        return LocalContactModel(position=np.array(p, float), force=force[tool], torque=torque[tool], stiffness=K, torque_stiffness=Kt)

    def _contact_stiffness_pcg(self, Kc_np, active, lever, pushes, free, dt, tool, info, tol, max_iterations, warm_start, stiffness_tol):
        """K and Kt of contact_stiffness by the "pcg" method (A assembled): the variational forms.

        K[b, a] = -sum_i Kc_i[b, a] + dt^2 b_b . A^-1 b_a. With approximate solutions x (residuals
        r = b - A x, errors e = A^-1 b - x) the plain b_b . x_a errs by (A^-1 b_b)^T A e_a, linear
        in e; b_b . x_a + x_b . r_a errs by -e_b^T A e_a, quadratic, whatever the initial guesses.
        Averaged with its transpose (the exact K is symmetric). Likewise the torque stiffness,
        Kt[c, a] = T0[c, a] + dt^2 g_c . A^-1 b_a with g_c,i = Kc_i (e_c x lever_i), gets
        g_c . x_a + y_c . r_a from the adjoint solves A y_c = g_c.
        """
        n = self.model.node_count
        cg, precondition, tol, max_iterations = self._contact_pcg_setup(tol, max_iterations)
        Kc_active = Kc_np[active]
        penalty = np.diag(Kc_active.sum(axis=0))  # the frozen-tissue stiffness's diagonal
        energy_test = None if stiffness_tol == np.inf else (penalty, dt, stiffness_tol)
        X, R = self._contact_solves(cg, precondition, pushes, (tool, "force"), warm_start, info, "", energy_test)
        Bm, Xm, Rm = (np.stack([v.reshape(-1) for v in vs], axis=1) for vs in (pushes, X, R))
        Q = Bm.T @ Xm + Xm.T @ Rm
        K = -Kc_active.sum(axis=0) + dt * dt * 0.5 * (Q + Q.T)
        energy_errors = info.pop("energy_errors")
        if all(e is not None for e in energy_errors):  # |dK_ba| <= dt^2 |e_a|_A |e_b|_A, so |dK|_F <= dt^2 sum_a |e_a|_A^2
            info["stiffness_error_estimate"] = float(self.contact_energy_safety * dt * dt * sum(energy_errors)
                                                     / max(np.linalg.norm(K), 1e-300))
        # Torque: T0[:, a] = -sum_i lever_i x (Kc_i e_a); g_c on the active nodes' free components.
        T0 = -np.stack([np.cross(lever, Kc_active[:, :, a]).sum(axis=0) for a in range(3)], axis=1)
        functionals = []
        for c in range(3):
            g = np.zeros((n, 3))
            g[active] = np.einsum("nij,nj->ni", Kc_active, np.cross(np.eye(3)[c], lever))
            functionals.append(g * free)
        Gm = np.stack([g.reshape(-1) for g in functionals], axis=1)
        Kt = T0 + dt * dt * (Gm.T @ Xm)
        scale = np.linalg.norm(Bm) * max(float(np.abs(lever).max()), 1e-300)
        if np.linalg.norm(Gm) > 1e-8 * scale:  # a sphere's g is rounding noise: its Kt is zero
            Y, _ = self._contact_solves(cg, precondition, functionals, (tool, "torque"), warm_start, info, "torque_")
            info.pop("torque_energy_errors")
            Ym = np.stack([y.reshape(-1) for y in Y], axis=1)
            Kt = Kt + dt * dt * (Ym.T @ Rm)
        if not info["converged"]:
            estimate = info["stiffness_error_estimate"]
            _log.warning("contact_stiffness: pcg did not meet its tolerances (relative residual %.1e, stiffness error %s) "
                         "in %d iterations (residuals %s, estimated stiffness error %s): the local contact model is "
                         "approximate", tol, stiffness_tol, max_iterations,
                         ", ".join(f"{r:.1e}" for r in info["residuals"] + info["torque_residuals"]),
                         "-" if estimate is None else f"{estimate:.1e}")
        return K, Kt

    def _contact_pcg_setup(self, tol, max_iterations):
        """The flexible CG and its preconditioner (prepared for self.A) for the contact solves."""
        model = self.model
        tol = self.contact_tol if tol is None else float(tol)
        max_iterations = self.contact_max_iterations if max_iterations is None else int(max_iterations)
        cg = getattr(self, "_contact_cg", None)
        if cg is None or cg.maxiter != max_iterations or cg.tol != tol:
            cg = self._contact_cg = FlexibleCG(model.node_count, model.device, tol=tol, maxiter=max_iterations)
        mg = self._contact_preconditioner()
        mg.prepare(self.A)
        smoother = self._contact_smoothers.get(self.contact_smoother)
        if smoother is None:
            smoother = self._contact_smoothers[self.contact_smoother] = make_smoother(self.contact_smoother, model)
        smoother.prepare(self.A)
        sweeps, coarse = self.contact_sweeps, self.contact_coarse_iterations

        def vcycle(r, z):
            mg.precondition(self.A, r, z, sweeps, coarse, smoother)

        if not (model.device.is_cuda and mg.capturable):
            return cg, vcycle, tol, max_iterations

        def precondition(r, z):
            # On cuda the V-cycle is a CUDA graph (on the H100 machine 4 ms per cycle launched
            # kernel by kernel, 0.3 ms replayed), captured at its second use (the first one
            # allocates its coarse CG and loads modules) and replayed while the arrays stay the
            # same: the Chebyshev smoother keeps its eigenvalue estimate on the device. A rebuilt
            # hierarchy (cracks) clears self._graphs.
            key = ("contact_vcycle", id(mg), self.A.values.ptr, r.ptr, z.ptr, id(smoother), sweeps, coarse)
            graph = self._graphs.get(key)
            if graph is None:
                if key not in self._graphs_pending:
                    self._graphs_pending.add(key)
                    vcycle(r, z)
                    return
                with wp.ScopedCapture(device=model.device) as capture:
                    vcycle(r, z)
                graph = self._graphs[key] = capture.graph
            wp.capture_launch(graph)

        return cg, precondition, tol, max_iterations

    @property
    def _contact_warm(self) -> dict:
        """(tool, "force" | "torque") -> the last pcg calls' solutions (host arrays, newest
        first), for warm starts."""
        if "_contact_warm_store" not in self.__dict__:
            self._contact_warm_store = {}
        return self._contact_warm_store

    @property
    def _contact_smoothers(self) -> dict:
        """name -> the fine smoother of the contact solves' V-cycle (kept: Chebyshev's
        eigenvalue estimate warm-starts from the last call)."""
        if "_contact_smoother_store" not in self.__dict__:
            self._contact_smoother_store = {}
        return self._contact_smoother_store

    def _contact_preconditioner(self):
        """The Galerkin multigrid whose symmetric V-cycle preconditions the contact solves: this
        solver's own (it follows handle rebuilds), else one built once on a "50/all" hierarchy."""
        if isinstance(self.linear, GalerkinMultigrid):
            return self.linear
        if getattr(self, "_contact_mg", None) is None:
            model = self.model
            hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, "50/all")
            self._contact_mg = GalerkinMultigrid(model, hierarchy, PRESETS["paper"])
        return self._contact_mg

    def _contact_solves(self, cg, precondition, rhs, key, warm_start, info, prefix, energy_test=None):
        """x_a = A^-1 rhs[a] by flexible CG, warm-started from the solutions stored under `key`;
        records iterations and residuals in info[prefix + "iterations" / "residuals"] (and
        clears info["converged"] if one did not converge). Returns the solutions and their
        residuals b - A x as host arrays, and stores the solutions for the next call.

        energy_test: (penalty, dt, target) for the force solves: also require the estimated
        error of K, safety * dt^2 r.B r (see FlexibleCG), to be below `target` times |K| (the
        Frobenius norm of the diagonal estimates so far, K_aa = -penalty[a] + dt^2 q_a). The
        solves then run in the order of decreasing penalty, so the largest entry sets the scale
        early. The safety factor is `contact_energy_safety`."""
        guesses = self._contact_initial_guesses(rhs, key) if warm_start else None
        info["warm_start"] = info["warm_start"] or guesses is not None
        count = len(rhs)
        solutions, residuals, iterations, relative = [None] * count, [None] * count, [0] * count, [0.0] * count
        energy_errors = [None] * count
        order = range(count) if energy_test is None else np.argsort(-np.abs(energy_test[0]), kind="stable")
        diagonal_sq = 0.0
        for a in order:
            self.host.to_device(self.b, rhs[a])
            if guesses is None:
                self.dv.zero_()
            else:
                self.host.to_device(self.dv, guesses[a])
            accept = None
            if energy_test is not None:
                penalty, dt, target = energy_test
                safety = self.contact_energy_safety

                def accept(rz, q, a=a, known=diagonal_sq):
                    K_aa = abs(penalty[a]) - dt * dt * q
                    return safety * dt * dt * rz <= target * np.sqrt(known + K_aa * K_aa)

            result = cg.solve(self.A, self.b, self.dv, precondition, accept)
            solutions[a] = self.host.to_host("dv", self.dv).copy()  # (kept: the buffer is reused)
            residuals[a] = self.host.to_host("r", cg.r).copy()
            iterations[a], relative[a], energy_errors[a] = result["iterations"], result["residual"], result["energy_error"]
            info["converged"] = info["converged"] and bool(result["converged"])
            if energy_test is not None:
                diagonal_sq += (abs(energy_test[0][a]) - energy_test[1] ** 2 * result["energy"]) ** 2
        info[prefix + "iterations"], info[prefix + "residuals"] = iterations, relative
        info[prefix + "energy_errors"] = energy_errors
        if all(np.all(np.isfinite(x)) for x in solutions):
            self._contact_warm[key] = (solutions + self._contact_warm.get(key, []))[: 3 * max(self.contact_history, 1)]
        else:
            self._contact_warm.pop(key, None)
        return solutions, residuals

    def _contact_initial_guesses(self, rhs, key):
        """Initial guesses for the solves A x_a = rhs[a] from the solutions X stored under `key`
        (the last `contact_history` calls'): x0_a = X c_a minimising the energy error
        |x0_a - A^-1 b_a|_A over span(X), i.e. (X^T A X) c_a = X^T b_a (a small system, solved
        on the directions of X that A does not see as nearly dependent). None when there is
        nothing to start from."""
        previous = self._contact_warm.get(key)
        if not previous or previous[0].shape[0] != self.model.node_count:
            return None
        X = np.stack([x.reshape(-1) for x in previous], axis=1)  # (3n, 3 h)
        AX = np.empty_like(X)
        for i in range(X.shape[1]):
            self.host.to_device(self.b, previous[i])
            linalg.matvec(self.A, self.b, self.dv)
            AX[:, i] = self.host.to_host("dv", self.dv).reshape(-1)
        B = np.stack([b.reshape(-1) for b in rhs], axis=1)
        G = X.T @ AX
        w, V = np.linalg.eigh(0.5 * (G + G.T))
        keep = w > 1e-10 * max(w.max(), 1e-300)
        if not keep.any():
            return None
        V, w = V[:, keep], w[keep]
        guesses = X @ (V @ ((V.T @ (X.T @ B)) / w[:, None]))
        if not np.all(np.isfinite(guesses)):
            return None
        return [guesses[:, a].reshape(-1, 3) for a in range(len(rhs))]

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


    def reaction_forces(self, state: State) -> np.ndarray:
        """Force the Dirichlet constraints exert on each node [N], (node_count, 3), quasi-statically:
        f_int(x) - m g (inertia of the constrained nodes neglected); zero on free components."""
        self._damage = state.damage
        self.elastic_energy(state.positions)
        f = self.f_int.numpy() - self.model.mass_host[:, None] * self.model.gravity
        f[~self.model.constrained] = 0.0
        return f

    def elastic_energy(self, positions: wp.array, control: Control | None = None) -> float:
        """Elastic energy [J] of the body at `positions` (plus the contact energy of `control`'s tools)."""
        self.energy.zero_()
        self.f_int.zero_()
        self.kw.zero_()
        self._evaluate(positions, self._zeros, 0.0, self._no_blocks, control=control)
        return float(self.energy.numpy()[0])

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
            + self.elastic_energy(self._trial, control)
            - dt * np.sum(v * external)
        )

    def _line_search_velocity(self, state_in, control, dt):
        if not hasattr(self, "_trial"):
            self._trial = wp.zeros_like(self.x_lin)
        v = self.v_k.numpy()
        dv = self.dv.numpy()
        phi0 = self._incremental_potential(state_in, control, dt, v)
        step = 1.0
        if not _below_rounding(self.b.numpy(), dv, phi0):
            for _ in range(30):
                if self._incremental_potential(state_in, control, dt, v + step * dv) <= phi0 + 1e-12 * abs(phi0):
                    break
                step *= 0.5
        self.dv.assign(step * dv)
        self.v_k.assign(v + step * dv)

    # -- static equilibrium -----------------------------------------------------------------------
    def solve_static(self, state: State, control: Control, tol: float = 1e-10, max_iterations: int = 50) -> dict:
        """Newton with a backtracking line search on Pi(x) = E(x) - x.(M g + f_ext) (E including
        the contact energy of `control`'s tools); moves `state`.

        Converged when the free-component force residual |M g + f_ext - f_int| is below tol times
        the force scale (the larger of the applied load and the internal forces: a tool pressing a
        body without gravity applies no load, yet forces balance), or when the Newton step has
        shrunk to rounding of the positions (1e-13 of the body size): for stiff bodies the
        residual cannot drop further, since a position rounding error dx already costs K dx of
        force. Returns {"iterations", "residual", "converged"}.
        """
        model = self.model
        n, device = model.node_count, model.device
        free = ~model.constrained  # (n, 3): the components the solve moves
        m = model.mass_host[:, None]
        load = m * model.gravity + control.external_force.numpy()
        size = _body_size(model)

        def potential(x_np):
            self.x_lin.assign(x_np)
            return self.elastic_energy(self.x_lin, control) - np.sum(x_np[free] * load[free])

        def assemble():
            self._assemble(self.x_lin, self._zeros, 1.0, 0.0, control, self._zeros, force_scale=1.0, inertia_scale=0.0)

        self._damage = state.damage
        saved_mode = self.project_hessian
        if self.line_search:
            self.project_hessian = "auto"
        residual, it = np.inf, 0
        try:
            for it in range(1, max_iterations + 1):
                wp.copy(self.x_lin, state.positions)
                self._newton_direction(assemble)
                b = self.b.numpy()[free]
                dx = self.dv.numpy()
                self.elastic_energy(self.x_lin)  # elastic forces alone (no contact) set the scale
                scale = max(np.linalg.norm(load[free]), np.linalg.norm(self.f_int.numpy()[free]), 1e-300)
                residual = np.linalg.norm(b) / scale
                if residual <= tol or np.abs(dx).max() <= 1e-13 * size:
                    return {"iterations": it - 1, "residual": float(residual), "converged": True}
                x0 = state.positions.numpy()
                step = 1.0
                pi0 = potential(x0) if self.line_search else 0.0
                if self.line_search and not _below_rounding(self.b.numpy(), dx, pi0):
                    for _ in range(30):
                        if potential(x0 + step * dx) <= pi0 + 1e-14 * abs(pi0):
                            break
                        step *= 0.5
                wp.launch(assembly.update_positions, dim=n, inputs=[self.dv, step], outputs=[state.positions], device=device)
        finally:
            self.project_hessian = saved_mode
        return {"iterations": it, "residual": float(residual), "converged": False}


def _below_rounding(b: np.ndarray, dx: np.ndarray, potential: float) -> bool:
    """Whether the Newton step's predicted energy decrease (b . dx / 2, b = -gradient) is too small
    to be measured against the potential in float64: then a line search only sees rounding noise
    and would refuse a good step, so the full Newton step is taken."""
    return abs(float(np.sum(b * dx))) < 1e-11 * max(abs(potential), 1e-300)


def _body_size(model) -> float:
    lo, hi = model.mesh.bounds
    return float(np.max(hi - lo))


class SolverGalerkinMG(SolverImplicit):
    """The paper's method: Galerkin multigrid linear solves (grid e.g. "50/all", "50/1000/all").

    split_handles: after a step in which edges broke (stress or cuts), reassign the handles by
        geodesic distance over intact edges and split those a crack cuts through
        (`hierarchy.rebuild_for_damage`), so the coarse levels never glue a crack shut. The
        samples are kept, so this is a reassignment, not a rebuild; it runs only when the
        damage changed (a one-integer device read per step tells).
    clustering: "geodesic" (the paper's) or "euclidean", the distances handles are sampled and
        assigned by (`hierarchy.build_hierarchy`); euclidean is a contrast that lets one handle
        glue together parts that are close in space but not along the body.
    """

    name = "multigrid"

    def __init__(self, model, grid: str = "50/all", options: MultigridOptions | str = "paper", split_handles: bool = True,
                 clustering: str = "geodesic", **kwargs):
        options = PRESETS[options] if isinstance(options, str) else options
        self.options = options
        self.base_hierarchy = self.hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, grid, clustering)
        self.split_handles = split_handles
        self._damage_seen = 0
        self._version_seen = 0
        self._counter = wp.zeros(1, dtype=wp.int32, device=model.device)
        self.handle_rebuilds = 0
        super().__init__(model, GalerkinMultigrid(model, self.hierarchy, options), **kwargs)

    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        if self.split_handles:
            self._follow_damage(state_in)
        super().step(state_in, state_out, control, dt)

    def _follow_damage(self, state: State) -> None:
        # Without stress fracture only cuts change the damage, and they bump damage_version:
        # then no device read is needed (it would cost a synchronisation every step).
        if not self.model.can_break and state.damage_version == self._version_seen:
            return
        self._version_seen = state.damage_version
        count = count_nonzero(state.damage, self._counter)
        if count == self._damage_seen:
            return
        model = self.model
        self.hierarchy = rebuild_for_damage(self.base_hierarchy, model.mesh, model.fixed_mask, model.pattern, state.damage.numpy() != 0)
        self.linear = GalerkinMultigrid(model, self.hierarchy, self.options)
        self._graphs.clear()
        self._graphs_pending.clear()
        self._damage_seen = count
        self.handle_rebuilds += 1


class SolverDirect(SolverImplicit):
    """Ground truth: Newton to convergence with a sparse direct solve and a line search."""

    name = "direct"
    contact_method = "direct"  # the reference: its local contact model factorises A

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


SOLVERS = {
    "multigrid": SolverGalerkinMG,
    "direct": SolverDirect,
    "pcg": SolverPCG,
    "jacobi": SolverJacobi,
}


def make_solver(name: str, model, **options):
    """A solver by name (see `SOLVERS`); options go to its constructor."""
    if name not in SOLVERS:
        raise SolverError(f"solver is {name!r}; allowed: {', '.join(SOLVERS)}")
    return SOLVERS[name](model, **options)
