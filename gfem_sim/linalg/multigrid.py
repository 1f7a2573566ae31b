"""Galerkin multigrid (paper sec. 3.2-3.3, after Xian et al. 2019) on the Warp device.

Each time the fine matrix A_1 changes (every Newton iteration) `prepare` rebuilds the coarse
operators A_{l+1} = U_l^T A_l U_l (eq. 14) through the gather maps of `hierarchy.py` and the
smoothers' diagonal inverses. `solve` then runs V-cycles: smooth (eq. 5), restrict the residual
with R = U^T (eq. 9-10), recurse, solve the coarsest level (CG with a fixed iteration count, or a
dense Cholesky factorisation), prolong the correction (eq. 13), optionally post-smooth. The
Cholesky factorisation runs on the device (`dense_cholesky.py`, on `cpu` and `cuda` alike), so a
step can be captured in a CUDA graph with either coarse solver.

Vectors on coarse levels hold 12 DOF per handle: vec(T) of its 3x4 affine map, column-major, so
entry 3c + r is T[r, c].
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg
import warp as wp
import warp.sparse as wps

from gfem_sim.errors import SolverError
from gfem_sim.fem.elasticity import free_projection
from gfem_sim.linalg import sparse as linalg
from gfem_sim.linalg.dense_cholesky import DeviceCholesky
from gfem_sim.linalg.hierarchy import Hierarchy
from gfem_sim.linalg.smoothers import JacobiSmoother, make_smoother
from gfem_sim.linalg.sparse import mat12d, vec12d

__all__ = ["COARSE_SOLVERS", "GalerkinMultigrid", "MultigridOptions"]

COARSE_SOLVERS = ("cg", "cholesky")


@dataclass(frozen=True)
class MultigridOptions:
    """How one V-cycle is run.

    smoother: fine-level smoother, "jacobi" (l1-Jacobi), "damped_jacobi", "gauss_seidel" or "chebyshev".
    pre_sweeps, post_sweeps: fine-level sweeps before restriction / after prolongation.
    coarse_sweeps: block-Jacobi sweeps (pre and post) on intermediate coarse levels.
    coarse_solver: "cg" (fixed iteration count) or "cholesky" (dense, exact, factored on the
        device).
    coarse_iterations: CG iterations on the coarsest level.
    cycles: V-cycles per linear solve.
    omega: damping of "damped_jacobi" sweeps.
    tolerance: None runs `cycles` V-cycles per solve (the paper's); a number makes the V-cycle
        the preconditioner of CG on the fine level, iterated to this relative residual
        (`mg_pcg.MultigridPCG`; pre_sweeps sweeps before and after the coarse correction).
    max_iterations: cap on those CG iterations (with `tolerance`).
    coarsening: the coarsest level holds at most 1/coarsening of the unknowns of the level
        below it: its handle count is capped there (`hierarchy.build_hierarchy`; 0: the grid's
        counts as given). On a small mesh the grid's 50 handles (600 unknowns) can hold more
        unknowns than the mesh itself, and factoring them densely every Newton iteration costs
        more than the rest of the step on the CPU (docs/node.md, "Real time on the CPU").
    """

    smoother: str = "jacobi"
    pre_sweeps: int = 3
    post_sweeps: int = 0
    coarse_sweeps: int = 2
    coarse_solver: str = "cg"
    coarse_iterations: int = 20
    cycles: int = 1
    omega: float = 0.67
    tolerance: float | None = None
    max_iterations: int = 200
    coarsening: float = 0.0

    def __post_init__(self):
        for name in ("pre_sweeps", "post_sweeps", "coarse_sweeps"):
            if getattr(self, name) < 0:
                raise SolverError(f"multigrid {name} is {getattr(self, name)}; it must be >= 0")
        if self.cycles < 1 or self.coarse_iterations < 1:
            raise SolverError("multigrid cycles and coarse_iterations must be >= 1")
        if self.coarse_solver not in COARSE_SOLVERS:
            raise SolverError(f"coarse_solver is {self.coarse_solver!r}; allowed: {', '.join(COARSE_SOLVERS)}")
        if self.tolerance is not None and not 0.0 < self.tolerance < 1.0:
            raise SolverError(f"multigrid tolerance is {self.tolerance}; it must be in (0, 1)")
        if self.max_iterations < 1:
            raise SolverError(f"multigrid max_iterations is {self.max_iterations}; it must be >= 1")
        if not self.coarsening >= 0.0:
            raise SolverError(f"multigrid coarsening is {self.coarsening}; it must be >= 0 (0: off)")


#: The paper's setting (sec. 4.1): 3 fine Jacobi sweeps (l1-Jacobi, see smoothers.py), 20 CG
#: iterations on the coarse level.
PAPER = MultigridOptions(smoother="jacobi", pre_sweeps=3, post_sweeps=0, coarse_solver="cg", coarse_iterations=20)
#: A standard symmetric V-cycle: pre- and post-smoothing on every level. l1-Jacobi rather than
#: Gauss-Seidel: with one Newton iteration per step, a tool bouncing off the tissue at 1 m/s made
#: the Gauss-Seidel cycle blow up (tests/test_contact.py), the l1-Jacobi one does not.
VCYCLE = MultigridOptions(smoother="jacobi", pre_sweeps=2, post_sweeps=2, coarse_solver="cg", coarse_iterations=20)
#: For accuracy: the symmetric V-cycle preconditions CG, iterated to a relative residual of
#: 1e-6 (docs/tradeoff.md compares smoothers and tolerances); the coarsest level is factored
#: exactly, so the preconditioner is linear. Graph-capturable (device Cholesky and a
#: device-side stop test: `device_cg.py`).
PCG = MultigridOptions(smoother="chebyshev", pre_sweeps=4, post_sweeps=4, coarse_solver="cholesky", tolerance=1e-6, max_iterations=200)
#: The default (issue 16): the same preconditioned CG, each linear solve only to 1e-2 of its
#: residual: an inexact Newton step, whose accuracy Newton's own test sets (the preset's Newton
#: settings: `solver_options.PRESET_NEWTON`). On the CPU at 5k tets it gives the errors of CG to
#: 1e-4 with half the CG iterations (docs/tradeoff.md). Its coarsest level keeps at most a
#: quarter of the unknowns below it: below ~6k tets that caps the grid's 50 handles (Newton's
#: test, not the coarse space, sets the accuracy; the step is 2-3x cheaper on the CPU there).
ACCURATE = MultigridOptions(**{**PCG.__dict__, "tolerance": 1e-2, "coarsening": 4.0})
PRESETS = {"accurate": ACCURATE, "paper": PAPER, "vcycle": VCYCLE, "pcg": PCG}


# ---------------------------------------------------------------------------------------------
# Transfer kernels. Long reductions are split into chunks (`linalg.chunk_ranges`) and combined
# with atomics, so a coarse block gathering hundreds of fine blocks is still many short threads.


@wp.kernel
def galerkin_first_level(
    task_owner: wp.array(dtype=wp.int32),
    task_start: wp.array(dtype=wp.int32),
    task_end: wp.array(dtype=wp.int32),
    gather_blocks: wp.array(dtype=wp.int32),
    fine_rows: wp.array(dtype=wp.int32),
    fine_cols: wp.array(dtype=wp.int32),
    fine_values: wp.array(dtype=wp.mat33d),
    homogeneous: wp.array(dtype=wp.vec4d),
    fixed: wp.array(dtype=wp.int32),
    coarse_values: wp.array3d(dtype=wp.float64),
):
    """Coarse block (H, K) sub-block (c, d) += sum Y_i[c] Y_j[d] P_i A_ij P_j with U_i = P_i (Y_i^T
    kron I3): the prolongation leaves a node's Dirichlet components alone (P_i)."""
    tid = wp.tid()
    task = tid // 16
    c = (tid % 16) // 4
    d = tid % 4
    acc = wp.mat33d()
    for g in range(task_start[task], task_end[task]):
        f = gather_blocks[g]
        i = fine_rows[f]
        j = fine_cols[f]
        A = free_projection(fixed[i]) * fine_values[f] * free_projection(fixed[j])
        acc = acc + (homogeneous[i][c] * homogeneous[j][d]) * A
    k = task_owner[task]
    for r in range(3):
        for s in range(3):
            wp.atomic_add(coarse_values, k, 3 * c + r, 3 * d + s, acc[r, s])


@wp.kernel
def galerkin_coarse_level(
    task_owner: wp.array(dtype=wp.int32),
    task_start: wp.array(dtype=wp.int32),
    task_end: wp.array(dtype=wp.int32),
    gather_blocks: wp.array(dtype=wp.int32),
    finer_values: wp.array3d(dtype=wp.float64),
    coarse_values: wp.array3d(dtype=wp.float64),
):
    """With I12 blocks the coarse block is the plain sum of the finer blocks it gathers."""
    tid = wp.tid()
    task = tid // 144
    r = (tid % 144) // 12
    s = tid % 12
    acc = wp.float64(0.0)
    for g in range(task_start[task], task_end[task]):
        acc = acc + finer_values[gather_blocks[g], r, s]
    wp.atomic_add(coarse_values, task_owner[task], r, s, acc)


@wp.kernel
def restrict_first_level(
    task_owner: wp.array(dtype=wp.int32),
    task_start: wp.array(dtype=wp.int32),
    task_end: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    homogeneous: wp.array(dtype=wp.vec4d),
    r_fine: wp.array(dtype=wp.vec3d),
    b_coarse: wp.array2d(dtype=wp.float64),
):
    """b_H[3c + k] += sum over nodes i of H of Y_i[c] r_i[k]  (b = U^T r)."""
    tid = wp.tid()
    task = tid // 12
    c = (tid % 12) // 3
    k = tid % 3
    acc = wp.float64(0.0)
    for g in range(task_start[task], task_end[task]):
        i = members[g]
        acc = acc + homogeneous[i][c] * r_fine[i][k]
    wp.atomic_add(b_coarse, task_owner[task], 3 * c + k, acc)


@wp.kernel
def restrict_coarse_level(
    task_owner: wp.array(dtype=wp.int32),
    task_start: wp.array(dtype=wp.int32),
    task_end: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    r_finer: wp.array2d(dtype=wp.float64),
    b_coarse: wp.array2d(dtype=wp.float64),
):
    tid = wp.tid()
    task = tid // 12
    k = tid % 12
    acc = wp.float64(0.0)
    for g in range(task_start[task], task_end[task]):
        acc = acc + r_finer[members[g], k]
    wp.atomic_add(b_coarse, task_owner[task], k, acc)


@wp.kernel
def prolong_first_level(
    handle_of: wp.array(dtype=wp.int32),
    homogeneous: wp.array(dtype=wp.vec4d),
    fixed: wp.array(dtype=wp.int32),
    e_coarse: wp.array(dtype=vec12d),
    x_fine: wp.array(dtype=wp.vec3d),
):
    """x_i += P_i T_h Y_i for the node's handle h (eq. 13 with P = U; P_i: free components)."""
    i = wp.tid()
    h = handle_of[i]
    if h >= 0:
        q = e_coarse[h]
        y = homogeneous[i]
        x_fine[i] = x_fine[i] + free_projection(fixed[i]) * wp.vec3d(
            y[0] * q[0] + y[1] * q[3] + y[2] * q[6] + y[3] * q[9],
            y[0] * q[1] + y[1] * q[4] + y[2] * q[7] + y[3] * q[10],
            y[0] * q[2] + y[1] * q[5] + y[2] * q[8] + y[3] * q[11],
        )


@wp.kernel
def prolong_coarse_level(handle_of: wp.array(dtype=wp.int32), e_coarse: wp.array(dtype=vec12d), x_finer: wp.array(dtype=vec12d)):
    i = wp.tid()
    h = handle_of[i]
    if h >= 0:
        x_finer[i] = x_finer[i] + e_coarse[h]


class _Tasks:
    """Chunked ranges of a CSR-like gather list, on the device."""

    def __init__(self, offsets: np.ndarray, items: np.ndarray, chunk: int, device):
        owner, start, end = linalg.chunk_ranges(offsets, chunk)
        self.count = int(owner.shape[0])
        self.owner = wp.array(owner, dtype=wp.int32, device=device)
        self.start = wp.array(start, dtype=wp.int32, device=device)
        self.end = wp.array(end, dtype=wp.int32, device=device)
        self.items = wp.array(items.astype(np.int32), dtype=wp.int32, device=device)


class _CoarseLevel:
    """Device data of one coarse level."""

    def __init__(self, level, device, chunk: int):
        n = level.count
        self.count = n
        self.A = wps.bsr_zeros(n, n, mat12d, device=device)
        wps.bsr_set_from_triplets(
            self.A,
            wp.array(level.rows, dtype=wp.int32, device=device),
            wp.array(level.columns, dtype=wp.int32, device=device),
            values=None,
            prune_numerical_zeros=False,
        )
        if not np.array_equal(self.A.columns.numpy()[: level.nnz], level.columns):
            raise SolverError("internal: coarse block pattern was reordered by warp.sparse")
        diag = np.flatnonzero(level.rows == level.columns)
        if diag.shape[0] != n:
            raise SolverError("internal: a coarse handle has no diagonal block")
        self.diag_index = wp.array(diag.astype(np.int32), dtype=wp.int32, device=device)
        linalg.row_tasks(self.A)  # now: a CUDA graph capture of the step cannot read the pattern back
        self.flat_values = self.A.values.view(wp.float64)  # (nnz, 12, 12)
        self.handle_of = wp.array(level.handle_of, dtype=wp.int32, device=device)
        self.gather = _Tasks(level.gather_offsets, level.gather_blocks, chunk, device)
        self.restrict = _Tasks(level.members_offsets, level.members, chunk, device)
        self.b = wp.zeros(n, dtype=vec12d, device=device)
        self.x = wp.zeros(n, dtype=vec12d, device=device)
        self.r = wp.zeros(n, dtype=vec12d, device=device)
        self.smoother = JacobiSmoother(n, device, self.diag_index, omega=1.0, block=(vec12d, mat12d), l1=True)


class GalerkinMultigrid:
    """The Galerkin multigrid linear solver for A x = b with A the fine BSR system matrix."""

    name = "multigrid"

    def __init__(self, model, hierarchy: Hierarchy, options: MultigridOptions = PAPER, chunk: int = 32,
                 device_coarse: bool = True, coarse_inverse: bool | None = None):
        self.model = model
        self.prepared = False
        """Whether `prepare` has run: the coarse operators and smoothers hold some matrix's data."""
        self.hierarchy = hierarchy
        self.options = options
        device = model.device
        self.device = device
        self.fine_smoother = make_smoother(options.smoother, model, options.omega)
        self.r_fine = wp.zeros(model.node_count, dtype=wp.vec3d, device=device)
        self.homogeneous = wp.array(hierarchy.homogeneous, dtype=wp.vec4d, device=device)
        self.fine_rows = wp.array(model.pattern.rows, dtype=wp.int32, device=device)
        self.fine_cols = wp.array(model.pattern.columns, dtype=wp.int32, device=device)
        self.levels = [_CoarseLevel(level, device, chunk) for level in hierarchy.levels]
        coarsest = self.levels[-1]
        if options.coarse_solver == "cg":
            self._cg = linalg.RowParallelCG12(coarsest.count, device, options.coarse_iterations)
        # device_coarse: factor the coarsest operator with this module's kernels, on every device:
        # LAPACK on the host (False) needs a copy and a sync on `cuda`, and on the CPU its result
        # depends on the BLAS kernels the CPU dispatches to, and its threads spin against the
        # node's own (measured: 17 ms idle, 431 ms with two other jobs on the 2 cores).
        self._dense = None
        if options.coarse_solver == "cholesky" and device_coarse:
            coarse = hierarchy.levels[-1]
            # One thread block is fastest on the CPU (24.6 against 28.8 ms for 600 rows); on a GPU
            # the right-looking variant spreads each trailing update over the SMs.
            method = "right_looking" if device.is_cuda else "single_block"
            # coarse_inverse (default: on a GPU): solve by a product with A^-1, formed at each
            # factorisation. On a GPU the substitutions, one thread block walking the tiles, were
            # most of a V-cycle (docs/tradeoff.md); on the CPU forming A^-1 costs more than they do.
            if coarse_inverse is None:
                coarse_inverse = device.is_cuda
            self._dense = DeviceCholesky(coarse.rows, coarse.columns, coarse.count, device, method=method,
                                         solve="inverse" if coarse_inverse else "substitution")
        self.capturable = options.coarse_solver == "cg" or self._dense is not None
        """Whether prepare and solve only launch device work (CUDA-graph safe)."""

    # -- per matrix ----------------------------------------------------------------------------
    def prepare(self, A) -> None:
        """Recompute coarse operators and smoother data for a new fine matrix A."""
        self.prepared = True
        self.fine_smoother.prepare(A)
        finer_values = None
        for k, lvl in enumerate(self.levels):
            lvl.A.values.zero_()
            if k == 0:
                wp.launch(
                    galerkin_first_level,
                    dim=lvl.gather.count * 16,
                    inputs=[lvl.gather.owner, lvl.gather.start, lvl.gather.end, lvl.gather.items,
                            self.fine_rows, self.fine_cols, A.values, self.homogeneous, self.model.fixed],
                    outputs=[lvl.flat_values],
                    device=self.device,
                )
            else:
                wp.launch(
                    galerkin_coarse_level,
                    dim=lvl.gather.count * 144,
                    inputs=[lvl.gather.owner, lvl.gather.start, lvl.gather.end, lvl.gather.items, finer_values],
                    outputs=[lvl.flat_values],
                    device=self.device,
                )
            lvl.smoother.prepare(lvl.A)
            finer_values = lvl.flat_values
        if self._dense is not None:
            self._dense.factor(self.levels[-1].A)
        elif self.options.coarse_solver == "cholesky":
            # Factored once per matrix: a preconditioned CG applies the cycle many times.
            dense = _bsr_to_dense(self.levels[-1].A)
            # Handles whose free nodes do not span 3D make the operator singular (positive
            # semi-definite) along affine maps that U sends to zero; a relative shift of 1e-12
            # keeps Cholesky defined and changes nothing that reaches the fine mesh.
            dense[np.diag_indices_from(dense)] += 1e-12 * max(np.abs(np.diag(dense)).max(), 1e-300)
            self._coarse_factor = scipy.linalg.cho_factor(dense)

    # -- per right-hand side -------------------------------------------------------------------
    def solve(self, A, b, x) -> None:
        """Improve x (initial guess, usually zero) towards A^-1 b with `options.cycles` V-cycles."""
        for _ in range(self.options.cycles):
            self._cycle_fine(A, b, x)

    def precondition(self, A, r, z, sweeps: int = 2, coarse_iterations: int | None = None, smoother=None) -> None:
        """z = B r: one symmetric V-cycle from z = 0, for use as a CG preconditioner.

        `sweeps` fine smoothing sweeps before restriction and as many after prolongation,
        whatever `options.pre_sweeps` / `post_sweeps` say (the paper's cycle pre-smooths only,
        which is not symmetric); the intermediate coarse levels smooth symmetrically already.
        `smoother`: a fine smoother to use instead of this cycle's own (`smoothers.py`; the
        caller prepares it for A). Every smoother here is symmetric as a pre/post pair (l1 or
        damped Jacobi, symmetric Gauss-Seidel, a Chebyshev polynomial), so B is symmetric
        positive definite up to the coarsest solve. That is a fixed number of CG iterations
        (`coarse_iterations`, default `options.coarse_iterations`), a slightly non-linear map of
        r: use a flexible outer CG (`linear_solvers.FlexibleCG`). With the "cholesky" coarse
        solver B is linear. Call `prepare(A)` first; device-only with the "cg" coarse solver.
        """
        if sweeps < 1:
            raise SolverError(f"preconditioner sweeps is {sweeps}; it must be >= 1")
        options, cg, fine_smoother = self.options, getattr(self, "_cg", None), self.fine_smoother
        self.options = replace(options, pre_sweeps=sweeps, post_sweeps=sweeps, cycles=1)
        if smoother is not None:
            self.fine_smoother = smoother
        if cg is not None and coarse_iterations is not None and coarse_iterations != cg.iterations:
            cache = self.__dict__.setdefault("_preconditioner_cg", {})
            if coarse_iterations not in cache:
                cache[coarse_iterations] = linalg.RowParallelCG12(self.levels[-1].count, self.device, coarse_iterations)
            self._cg = cache[coarse_iterations]
        try:
            z.zero_()
            self._cycle_fine(A, r, z)
        finally:
            self.options, self.fine_smoother = options, fine_smoother
            if cg is not None:
                self._cg = cg

    def _cycle_fine(self, A, b, x):
        opt = self.options
        self.fine_smoother.smooth(A, b, x, opt.pre_sweeps)
        linalg.residual(A, b, x, self.r_fine)
        first = self.levels[0]
        first.b.zero_()
        wp.launch(
            restrict_first_level,
            dim=first.restrict.count * 12,
            inputs=[first.restrict.owner, first.restrict.start, first.restrict.end, first.restrict.items,
                    self.homogeneous, self.r_fine],
            outputs=[first.b.view(wp.float64)],
            device=self.device,
        )
        self._cycle_coarse(0)
        wp.launch(prolong_first_level, dim=A.nrow, inputs=[first.handle_of, self.homogeneous, self.model.fixed, first.x], outputs=[x], device=self.device)
        self.fine_smoother.smooth(A, b, x, opt.post_sweeps)

    def _cycle_coarse(self, k: int):
        lvl = self.levels[k]
        lvl.x.zero_()
        if k == len(self.levels) - 1:
            self._solve_coarsest(lvl)
            return
        sweeps = self.options.coarse_sweeps
        lvl.smoother.smooth(lvl.A, lvl.b, lvl.x, sweeps)
        linalg.residual(lvl.A, lvl.b, lvl.x, lvl.r)
        nxt = self.levels[k + 1]
        nxt.b.zero_()
        wp.launch(
            restrict_coarse_level,
            dim=nxt.restrict.count * 12,
            inputs=[nxt.restrict.owner, nxt.restrict.start, nxt.restrict.end, nxt.restrict.items, lvl.r.view(wp.float64)],
            outputs=[nxt.b.view(wp.float64)],
            device=self.device,
        )
        self._cycle_coarse(k + 1)
        wp.launch(prolong_coarse_level, dim=lvl.count, inputs=[nxt.handle_of, nxt.x], outputs=[lvl.x], device=self.device)
        lvl.smoother.smooth(lvl.A, lvl.b, lvl.x, sweeps)

    def _solve_coarsest(self, lvl):
        if self.options.coarse_solver == "cg":
            # Preconditioned by the (l1) 12x12 diagonal blocks: the paper's plain CG, block-scaled.
            self._cg.solve(lvl.A, lvl.smoother.dinv, lvl.b, lvl.x)
            return
        if self._dense is not None:
            self._dense.solve(lvl.b, lvl.x)
            return
        solution = scipy.linalg.cho_solve(self._coarse_factor, lvl.b.numpy().ravel())
        lvl.x.assign(solution.reshape(-1, 12))


def _bsr_to_dense(A) -> np.ndarray:
    n, bs = A.nrow, A.block_shape[0]
    offsets = A.offsets.numpy()[: n + 1]
    nnz = int(offsets[-1])
    cols = A.columns.numpy()[:nnz]
    values = A.values.numpy()[:nnz]
    dense = np.zeros((n * bs, n * bs))
    rows = np.repeat(np.arange(n), np.diff(offsets))
    for k in range(nnz):
        r, c = rows[k], cols[k]
        dense[r * bs : (r + 1) * bs, c * bs : (c + 1) * bs] = values[k]
    return dense
