"""The local contact model: the wrench on a tool and its derivative, tissue response included.

    local = LocalContactSolver(solver)             # beside the solver that steps the body
    model = local.stiffness(state, control, dt)    # a haptics.rendering.LocalContactModel

Moving the tool by dp pushes the contact nodes by K_c dp; the tissue answers within one step by
dx = dt^2 A^-1 K_c dp (A the step's system matrix), so the force changes by -sum K_c (dp - dx).
With friction K_c includes its Hessian: sticking nodes are dragged along tangentially.
The solves reuse the solver's matrix and, for the multigrid, its hierarchy as preconditioner.
"""

from __future__ import annotations

import logging

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError
from gfem_sim.fem.contact import contact_node_stiffness, friction_node_stiffness
from gfem_sim.haptics.rendering import LocalContactModel
from gfem_sim.linalg import sparse as linalg
from gfem_sim.linalg.hierarchy import build_hierarchy
from gfem_sim.linalg.linear_solvers import DirectSolver, FlexibleCG
from gfem_sim.linalg.mg_pcg import MultigridPCG
from gfem_sim.linalg.multigrid import PRESETS, GalerkinMultigrid
from gfem_sim.linalg.smoothers import make_smoother
from gfem_sim.solvers.implicit import SolverImplicit, SolverPCG
from gfem_sim.state import Control, State

__all__ = ["LocalContactSolver"]

_log = logging.getLogger("gfem")


class LocalContactSolver:
    """Computes the local contact model of a solver's body for the haptic loop (see `stiffness`)."""

    #: Defaults of the "pcg" method. Each solve stops when its relative residual is below
    #: `tol` and the stiffness's estimated error (energy-norm test, see
    #: `_solves`) below `stiffness_tol` of |K|, with `energy_safety` the
    #: factor by which r.B r is taken to underestimate the energy error (4.5 to 7 measured at
    #: 35k tets), in at most `max_iterations` iterations. The V-cycle preconditioner
    #: runs `sweeps` sweeps of its own `smoother` before and after the coarse
    #: correction and `coarse_iterations` CG iterations on the coarsest level; warm
    #: starts use the solutions of `history` previous calls.
    #: Measured on the block scene (35k tets, sphere 1.5 mm in, cold start, to a residual of
    #: 3e-3): Chebyshev x4 needs 7-10 iterations per solve, l1-Jacobi x2 (the paper's smoother)
    #: 25-33 and twice the time, symmetric Gauss-Seidel x1 10-13; deeper or finer hierarchies
    #: gain less than a better smoother; more than 5 coarse iterations buy nothing. A residual
    #: test alone does not bound K's error: warm-started solves at 3e-3 left up to 1.5 % (the
    #: error sits in smooth modes, where residuals are small), and the amplification (contact
    #: penalty over tissue stiffness, ~30 here) grows as the mesh is refined; with the energy
    #: test the measured error was below 1e-3 at 5k and 35k tets.
    tol = 1e-2
    stiffness_tol = 1e-3
    energy_safety = 10.0
    max_iterations = 100
    smoother = "chebyshev"
    sweeps = 4
    coarse_iterations = 5
    history = 2
    reuse_step_preconditioner = True
    """Precondition with the step's V-cycle as its last Newton iteration left it (the solver's
    own multigrid, same smoother) instead of preparing one for the end-of-step matrix."""

    def __init__(self, solver):
        # The solves need an implicit step's system matrix: an explicit solver gets a PCG solver
        # of the same model for the assembly (its V-cycle preconditioner is built once, below).
        self.solver = solver if isinstance(solver, SolverImplicit) else SolverPCG(solver.model)
        self.model = solver.model
        self.method = "direct" if isinstance(self.solver.linear, DirectSolver) else "pcg"
        """Default method: the direct reference factorises A; every other solver uses "pcg"."""
        self.info: dict | None = None
        """What the last `stiffness` call did (see there)."""
        self._warm = {}  # (tool, "force" | "torque") -> the last pcg calls' solutions, newest first
        self._smoothers = {}  # name -> smoother (kept: Chebyshev's eigenvalue estimate warm-starts)
        self._cg = None
        self._mg = None

    def stiffness(self, state: State, control: Control, dt: float, tool=0, method: str | None = None,
                  refinements: int = 32, tol: float | None = None, max_iterations: int | None = None,
                  warm_start: bool = True, stiffness_tol: float | None = None, origin=None) -> LocalContactModel:
        """The local contact model of `tool` at `state` for the haptic loop (haptics/rendering.py).

        tool: a tool index, or the indices of the tools that move together as one instrument (a
        grasper's jaws): their wrenches add up, and so do their nodes' stiffnesses. origin: the
        point [m] torques are taken about and the model's position (None: the first tool's).

        Returns a LocalContactModel: the wrench on the tool and its derivative with respect to the
        tool's translation, including the tissue's response over one step: moving the tool by dp
        pushes the contact nodes by K_c dp, the tissue answers with dx = dt^2 A^-1 K_c dp (A the
        step's system matrix, assembled at `state`), and the force changes by -sum K_c (dp - dx).
        Three linear solves with right-hand sides b_a = K_c e_a, by `method` (default: the
        `self.method`: "pcg"; "direct" for SolverDirect, the reference):

        "pcg"     flexible CG on the device (`linear_solvers.FlexibleCG`) preconditioned by one
                  symmetric V-cycle of this solver's Galerkin multigrid with a Chebyshev smoother
                  (`GalerkinMultigrid.precondition`; solvers without a multigrid build a "50/all"
                  hierarchy once). Each solve runs until its relative residual |b - A x| / |b|
                  is below `tol` (default `self.tol`) and, for the three force solves, the
                  estimated error of K below `stiffness_tol` |K| (default
                  `stiffness_tol`; inf: the residual test alone), in at most
                  `max_iterations` (default `self.max_iterations`) iterations. With
                  `warm_start` the solves start from the best combination (a Galerkin
                  projection) of the solutions of this tool's last `self.history` calls: the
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
        Every call leaves `self.info`: {"method", "active_nodes",
        "iterations" and "residuals" (relative) of the three force solves, "torque_iterations"
        and "torque_residuals" of the torque solves (empty when none ran),
        "stiffness_error_estimate" (pcg: the energy test's estimate of |K - K_exact| / |K|),
        "converged", "warm_start" (whether the pcg solves started from previous solutions)};
        residuals and estimates are None where not measured ("direct", "refine"). A pcg solve
        that reaches its iteration cap or breaks down still returns the model, with "converged"
        False and a warning in the "gfem" log: check it where a stiffness must be trusted.
        """
        model = self.model
        n, device = model.node_count, model.device
        method = self.method if method is None else method
        if method not in ("pcg", "direct", "refine"):
            raise SolverError(f"local contact model method is {method!r}; allowed: pcg, direct, refine")
        tools = [int(tool)] if np.ndim(tool) == 0 else [int(k) for k in tool]
        for k in tools:
            if not 0 <= k < control.tool_count:
                raise SolverError(f"tool {k} is not among the {control.tool_count} tools of this control")
        all_force, all_torque, _ = self.solver.contact_wrench(state, control, node_forces=False)
        p = np.array(control.tools[tools[0]].position if origin is None else origin, float)
        lever_of = [control.tools[k].position - p for k in tools]
        force = sum(all_force[k] for k in tools)
        torque = sum(all_torque[k] + np.cross(lever_of[j], all_force[k]) for j, k in enumerate(tools))
        friction = self.solver.friction_reference(state)
        Kc_np = points_np = None
        for k in tools:  # a node touches one jaw at a time, so its contact point is that jaw's
            Kc = wp.zeros(n, dtype=wp.mat33d, device=device)
            points = wp.zeros(n, dtype=wp.vec3d, device=device)
            wp.launch(contact_node_stiffness, dim=n, inputs=[state.positions, model.contact_area, model.fixed, control.tool_data, k],
                      outputs=[Kc, points], device=device)
            if friction is not None and control.tools[k].friction > 0.0:  # sticking nodes follow the tool tangentially
                wp.launch(friction_node_stiffness, dim=n, inputs=[state.positions, friction[0], model.contact_area, model.fixed,
                                                                  control.tool_data, k, friction[1]],
                          outputs=[Kc, points], device=device)
            Kc_k = self.solver.host.to_host("Kc", Kc)  # pinned buffers, rewritten at the next call
            points_k = self.solver.host.to_host("points", points)
            if Kc_np is None:
                Kc_np, points_np = Kc_k, points_k
                if len(tools) > 1:
                    Kc_np, points_np = Kc_np.copy(), points_np.copy()
            else:
                touching = np.abs(Kc_k).reshape(n, -1).max(axis=1) > 0.0
                Kc_np += Kc_k
                points_np[touching] = points_k[touching]
        tool = tuple(tools) if len(tools) > 1 else tools[0]  # the warm starts' key
        if control.grab is not None and 0 in tools:  # grabbed nodes: d(spring force)/d(tool motion) = k I
            grab = control.grab
            np.add.at(Kc_np, grab.nodes, grab.stiffness[:, None, None] * np.eye(3))
            points_np[grab.nodes] = grab.targets
        active = np.flatnonzero(np.abs(Kc_np).reshape(n, -1).max(axis=1) > 0.0)
        K = np.zeros((3, 3))
        Kt = np.zeros((3, 3))
        info = {"method": method, "active_nodes": int(active.size), "iterations": [0, 0, 0], "residuals": [None, None, None],
                "torque_iterations": [], "torque_residuals": [], "stiffness_error_estimate": None, "converged": True,
                "warm_start": False}
        if not active.size:
            self._warm.pop((tool, "force"), None)  # out of contact: the next contact starts afresh
            self._warm.pop((tool, "torque"), None)
            self.info = info
            return LocalContactModel(position=p, force=force, torque=torque, stiffness=K, torque_stiffness=Kt)
        self.solver.assemble_system(state, control, dt)
        free = (~model.constrained).astype(np.float64)
        pushes = [Kc_np[:, :, a] * free for a in range(3)]  # force on each node per unit tool motion along a
        lever = points_np[active] - p
        if method == "pcg":
            stiffness_tol = self.stiffness_tol if stiffness_tol is None else stiffness_tol
            stiffness_tol = np.inf if stiffness_tol is None else float(stiffness_tol)
            K, Kt = self._pcg(Kc_np, active, lever, pushes, free, dt, tool, info, tol, max_iterations, warm_start,
                                                stiffness_tol)
        else:
            if method == "direct":
                linear = DirectSolver()
                linear.prepare(self.solver.A)
            else:
                self.solver.linear.prepare(self.solver.A)
                info["iterations"] = [refinements] * 3
                info["converged"] = None  # not measured
            for a in range(3):
                self.solver.host.to_device(self.solver.b, pushes[a])
                if method == "direct":
                    linear.solve(self.solver.A, self.solver.b, self.solver.dv)
                else:
                    self.solver._refined_solve(refinements)
                relative = np.eye(3)[a] - dt * dt * self.solver.dv.numpy()[active]  # dp - dx per node
                node_df = np.einsum("nij,nj->ni", Kc_np[active], relative)
                K[:, a] = -node_df.sum(axis=0)
                Kt[:, a] = -np.cross(lever, node_df).sum(axis=0)
        self.info = info
        return LocalContactModel(position=p, force=force, torque=torque, stiffness=K, torque_stiffness=Kt)

    def _pcg(self, Kc_np, active, lever, pushes, free, dt, tool, info, tol, max_iterations, warm_start, stiffness_tol):
        """K and Kt of `stiffness` by the "pcg" method (A assembled): the variational forms.

        K[b, a] = -sum_i Kc_i[b, a] + dt^2 b_b . A^-1 b_a. With approximate solutions x (residuals
        r = b - A x, errors e = A^-1 b - x) the plain b_b . x_a errs by (A^-1 b_b)^T A e_a, linear
        in e; b_b . x_a + x_b . r_a errs by -e_b^T A e_a, quadratic, whatever the initial guesses.
        Averaged with its transpose (the exact K is symmetric). Likewise the torque stiffness,
        Kt[c, a] = T0[c, a] + dt^2 g_c . A^-1 b_a with g_c,i = Kc_i (e_c x lever_i), gets
        g_c . x_a + y_c . r_a from the adjoint solves A y_c = g_c.
        """
        n = self.model.node_count
        cg, precondition, tol, max_iterations = self._pcg_setup(tol, max_iterations)
        Kc_active = Kc_np[active]
        penalty = np.diag(Kc_active.sum(axis=0))  # the frozen-tissue stiffness's diagonal
        energy_test = None if stiffness_tol == np.inf else (penalty, dt, stiffness_tol)
        X, R = self._solves(cg, precondition, pushes, (tool, "force"), warm_start, info, "", energy_test)
        Bm, Xm, Rm = (np.stack([v.reshape(-1) for v in vs], axis=1) for vs in (pushes, X, R))
        Q = Bm.T @ Xm + Xm.T @ Rm
        K = -Kc_active.sum(axis=0) + dt * dt * 0.5 * (Q + Q.T)
        energy_errors = info.pop("energy_errors")
        if all(e is not None for e in energy_errors):  # |dK_ba| <= dt^2 |e_a|_A |e_b|_A, so |dK|_F <= dt^2 sum_a |e_a|_A^2
            info["stiffness_error_estimate"] = float(self.energy_safety * dt * dt * sum(energy_errors)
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
            Y, _ = self._solves(cg, precondition, functionals, (tool, "torque"), warm_start, info, "torque_")
            info.pop("torque_energy_errors")
            Ym = np.stack([y.reshape(-1) for y in Y], axis=1)
            Kt = Kt + dt * dt * (Ym.T @ Rm)
        if not info["converged"]:
            estimate = info["stiffness_error_estimate"]
            _log.warning("local contact model: pcg did not meet its tolerances (relative residual %.1e, stiffness error %s) "
                         "in %d iterations (residuals %s, estimated stiffness error %s): the local contact model is "
                         "approximate", tol, stiffness_tol, max_iterations,
                         ", ".join(f"{r:.1e}" for r in info["residuals"] + info["torque_residuals"]),
                         "-" if estimate is None else f"{estimate:.1e}")
        return K, Kt

    def _pcg_setup(self, tol, max_iterations):
        """The flexible CG and its preconditioner (prepared for self.solver.A) for the contact solves."""
        model = self.model
        tol = self.tol if tol is None else float(tol)
        max_iterations = self.max_iterations if max_iterations is None else int(max_iterations)
        cg = self._cg
        if cg is None or cg.maxiter != max_iterations or cg.tol != tol:
            cg = self._cg = FlexibleCG(model.node_count, model.device, tol=tol, maxiter=max_iterations)
        mg = self._preconditioner()
        if self.reuse_step_preconditioner and mg is not self._mg and mg.prepared and mg.options.smoother == self.smoother:
            # The step's own V-cycle, as its last Newton iteration prepared it: a preconditioner
            # of a nearby matrix changes how fast CG converges, not what it converges to.
            smoother, sweeps, coarse = None, mg.options.pre_sweeps, mg.options.coarse_iterations
        else:
            mg.prepare(self.solver.A)
            smoother = self._smoothers.get(self.smoother)
            if smoother is None:
                smoother = self._smoothers[self.smoother] = make_smoother(self.smoother, model)
            smoother.prepare(self.solver.A)
            sweeps, coarse = self.sweeps, self.coarse_iterations

        def vcycle(r, z):
            mg.precondition(self.solver.A, r, z, sweeps, coarse, smoother)

        if not (self.solver.use_graph and mg.capturable):  # replayed where the step is
            return cg, vcycle, tol, max_iterations

        def precondition(r, z):
            # The V-cycle is a graph (a CUDA graph: on the H100 machine 4 ms per cycle launched
            # kernel by kernel, 0.3 ms replayed; on the CPU a recorded launch list), captured at its second use (the first one
            # allocates its coarse CG and loads modules) and replayed while the arrays stay the
            # same: the Chebyshev smoother keeps its eigenvalue estimate on the device. A rebuilt
            # hierarchy (cracks) clears self.solver.graphs.
            key = ("contact_vcycle", id(mg), self.solver.A.values.ptr, r.ptr, z.ptr, id(smoother), sweeps, coarse)
            graph = self.solver.graphs.get(key)
            if graph is None:
                if key not in self.solver.graphs_pending:
                    self.solver.graphs_pending.add(key)
                    vcycle(r, z)
                    return
                with wp.ScopedCapture(device=model.device) as capture:
                    vcycle(r, z)
                graph = self.solver.graphs[key] = capture.graph
            wp.capture_launch(graph)

        return cg, precondition, tol, max_iterations

    def _preconditioner(self):
        """The Galerkin multigrid whose symmetric V-cycle preconditions the contact solves: this
        solver's own (it follows handle rebuilds), else one built once on a "50/all" hierarchy."""
        linear = self.solver.linear
        if isinstance(linear, MultigridPCG):  # preset pcg: the V-cycle its CG already uses
            linear = linear.multigrid
        if isinstance(linear, GalerkinMultigrid):
            return linear
        if self._mg is None:
            model = self.model
            hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, "50/all")
            self._mg = GalerkinMultigrid(model, hierarchy, PRESETS["paper"])
        return self._mg

    def _solves(self, cg, precondition, rhs, key, warm_start, info, prefix, energy_test=None):
        """x_a = A^-1 rhs[a] by flexible CG, warm-started from the solutions stored under `key`;
        records iterations and residuals in info[prefix + "iterations" / "residuals"] (and
        clears info["converged"] if one did not converge). Returns the solutions and their
        residuals b - A x as host arrays, and stores the solutions for the next call.

        energy_test: (penalty, dt, target) for the force solves: also require the estimated
        error of K, safety * dt^2 r.B r (see FlexibleCG), to be below `target` times |K| (the
        Frobenius norm of the diagonal estimates so far, K_aa = -penalty[a] + dt^2 q_a). The
        solves then run in the order of decreasing penalty, so the largest entry sets the scale
        early. The safety factor is `energy_safety`."""
        guesses = self._initial_guesses(rhs, key) if warm_start else None
        info["warm_start"] = info["warm_start"] or guesses is not None
        count = len(rhs)
        solutions, residuals, iterations, relative = [None] * count, [None] * count, [0] * count, [0.0] * count
        energy_errors = [None] * count
        order = range(count) if energy_test is None else np.argsort(-np.abs(energy_test[0]), kind="stable")
        diagonal_sq = 0.0
        for a in order:
            self.solver.host.to_device(self.solver.b, rhs[a])
            if guesses is None:
                self.solver.dv.zero_()
            else:
                self.solver.host.to_device(self.solver.dv, guesses[a])
            accept = None
            if energy_test is not None:
                penalty, dt, target = energy_test
                safety = self.energy_safety

                def accept(rz, q, a=a, known=diagonal_sq):
                    K_aa = abs(penalty[a]) - dt * dt * q
                    return safety * dt * dt * rz <= target * np.sqrt(known + K_aa * K_aa)

            result = cg.solve(self.solver.A, self.solver.b, self.solver.dv, precondition, accept)
            solutions[a] = self.solver.host.to_host("dv", self.solver.dv).copy()  # (kept: the buffer is reused)
            residuals[a] = self.solver.host.to_host("r", cg.r).copy()
            iterations[a], relative[a], energy_errors[a] = result["iterations"], result["residual"], result["energy_error"]
            info["converged"] = info["converged"] and bool(result["converged"])
            if energy_test is not None:
                diagonal_sq += (abs(energy_test[0][a]) - energy_test[1] ** 2 * result["energy"]) ** 2
        info[prefix + "iterations"], info[prefix + "residuals"] = iterations, relative
        info[prefix + "energy_errors"] = energy_errors
        if all(np.all(np.isfinite(x)) for x in solutions):
            self._warm[key] = (solutions + self._warm.get(key, []))[: 3 * max(self.history, 1)]
        else:
            self._warm.pop(key, None)
        return solutions, residuals

    def _initial_guesses(self, rhs, key):
        """Initial guesses for the solves A x_a = rhs[a] from the solutions X stored under `key`
        (the last `self.history` calls'): x0_a = X c_a minimising the energy error
        |x0_a - A^-1 b_a|_A over span(X), i.e. (X^T A X) c_a = X^T b_a (a small system, solved
        on the directions of X that A does not see as nearly dependent). None when there is
        nothing to start from."""
        previous = self._warm.get(key)
        if not previous or previous[0].shape[0] != self.model.node_count:
            return None
        X = np.stack([x.reshape(-1) for x in previous], axis=1)  # (3n, 3 h)
        AX = np.empty_like(X)
        for i in range(X.shape[1]):
            self.solver.host.to_device(self.solver.b, previous[i])
            linalg.matvec(self.solver.A, self.solver.b, self.solver.dv)
            AX[:, i] = self.solver.host.to_host("dv", self.solver.dv).reshape(-1)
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
