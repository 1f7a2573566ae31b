"""Linear solvers for the Newton systems A dx = b, all behind one small interface.

    prepare(A)        once per matrix (diagonal inverses, coarse operators, ...)
    solve(A, b, x)    x: initial guess (zero) in, solution out
    capturable        True if both only launch device work (CUDA-graph safe)

`DirectSolver` (sparse LU on the host) is the ground truth; `PCGSolver` is block-Jacobi
preconditioned CG from `warp.optim.linear`, to a tolerance or for a fixed iteration count;
`JacobiSolver` is damped block Jacobi only. The Galerkin multigrid (`multigrid.py`) has the same
interface. `FlexibleCG` is a tolerance-driven CG on the device with any (possibly slightly
non-linear) preconditioner, e.g. the multigrid's symmetric V-cycle: it solves the contact
stiffness's systems (`SolverImplicit.contact_stiffness`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spsl
import warp as wp
import warp.optim.linear as wpl

from gfem_sim.errors import SolverError
from gfem_sim.linalg.smoothers import JacobiSmoother
from gfem_sim.linalg.sparse import FixedIterationCG

__all__ = ["DirectSolver", "FlexibleCG", "JacobiSolver", "PCGSolver", "bsr_to_scipy"]


def bsr_to_scipy(A) -> sps.csr_matrix:
    """A warp.sparse BsrMatrix as a scipy CSR matrix (host copy)."""
    n = A.nrow
    offsets = A.offsets.numpy()[: n + 1]
    nnz = int(offsets[-1])
    bsr = sps.bsr_matrix(
        (A.values.numpy()[:nnz], A.columns.numpy()[:nnz], offsets),
        shape=(n * A.block_shape[0], A.ncol * A.block_shape[1]),
    )
    return bsr.tocsr()


class DirectSolver:
    """Sparse direct solve (SuperLU through scipy) on the host: the reference solution."""

    name = "direct"
    capturable = False

    def prepare(self, A) -> None:
        self._lu = spsl.splu(bsr_to_scipy(A).tocsc())

    def solve(self, A, b, x) -> None:
        solution = self._lu.solve(b.numpy().ravel())
        if not np.all(np.isfinite(solution)):
            raise SolverError("direct solve produced non-finite values: the system matrix is singular")
        x.assign(solution.reshape(-1, 3))


@wp.kernel
def _apply_block_diagonal(
    dinv: wp.array(dtype=wp.mat33d), x: wp.array(dtype=wp.vec3d), y: wp.array(dtype=wp.vec3d),
    alpha: wp.float64, beta: wp.float64, z: wp.array(dtype=wp.vec3d),
):
    i = wp.tid()
    z[i] = alpha * (dinv[i] * x[i]) + beta * y[i]


class PCGSolver:
    """Conjugate gradients preconditioned by the inverse diagonal 3x3 blocks.

    tol: relative residual tolerance, solved by `warp.optim.linear.cg` (then `maxiter` bounds
    the work and the host checks the residual every 10 iterations); or None for exactly
    `maxiter` iterations of the fused `linalg.FixedIterationCG` (no host synchronisation,
    graph capturable).
    """

    name = "pcg"

    def __init__(self, model, maxiter: int = 50, tol: float | None = None):
        if maxiter < 1:
            raise SolverError(f"pcg maxiter is {maxiter}; it must be >= 1")
        self.maxiter, self.tol = maxiter, tol
        self.capturable = tol is None
        self._jacobi = JacobiSmoother(model.node_count, model.device, model.diag_index, l1=False)  # plain block-diagonal preconditioner
        n = model.node_count
        dinv = self._jacobi.dinv

        def matvec(x, y, z, alpha, beta):
            wp.launch(_apply_block_diagonal, dim=n, inputs=[dinv, x, y, wp.float64(alpha), wp.float64(beta)], outputs=[z], device=model.device)

        self._M = wpl.LinearOperator((3 * n, 3 * n), wp.float64, model.device, matvec)
        self._cg = None
        self._fixed = None if tol is not None else FixedIterationCG(n, wp.vec3d, model.device, maxiter)
        self.last_iterations = None

    def prepare(self, A) -> None:
        self._jacobi.prepare(A)

    def solve(self, A, b, x) -> None:
        if self._fixed is not None:
            self._fixed.solve(A, self._jacobi.dinv, b, x)
            return
        if self._cg is None:
            self._cg = wpl.cg(
                A, b, x,
                tol=0.0 if self.tol is None else self.tol,
                maxiter=self.maxiter,
                M=self._M,
                check_every=0 if self.tol is None else 10,
                use_cuda_graph=False,
                run=False,
            )
        self.last_iterations = self._cg(A, b, x)


class JacobiSolver:
    """`sweeps` l1 block-Jacobi sweeps: the smoother alone, without the coarse levels."""

    name = "jacobi"
    capturable = True

    def __init__(self, model, sweeps: int = 20):
        if sweeps < 1:
            raise SolverError(f"jacobi sweeps is {sweeps}; it must be >= 1")
        self.sweeps = sweeps
        self._smoother = JacobiSmoother(model.node_count, model.device, model.diag_index)  # l1: stable in time

    def prepare(self, A) -> None:
        self._smoother.prepare(A)

    def solve(self, A, b, x) -> None:
        self._smoother.smooth(A, b, x, self.sweeps)


# -- flexible preconditioned CG ----------------------------------------------------------------
# Scalars live in device arrays indexed by the iteration (rz[k] = z_k . r_k, zr[k] = z_k . r_{k-1},
# pap[k] = p_k . A p_k, rr[k] = r_{k+1} . r_{k+1}, pr[k] = p_k . r_k), so alpha and beta are formed
# on the device and the host reads one column of five numbers per iteration to decide whether
# to stop.


@wp.kernel
def _fcg_start(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    b: wp.array(dtype=wp.vec3d),
    x: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.vec3d),
    r_prev: wp.array(dtype=wp.vec3d),
    p: wp.array(dtype=wp.vec3d),
    norms: wp.array(dtype=wp.float64),
):
    # r = b - A x, r_prev = 0, p = 0; norms = (b.b, r.r, x.(b + r) = 2 b.x - x.A x)
    i = wp.tid()
    acc = b[i]
    for k in range(offsets[i], offsets[i + 1]):
        acc = acc - values[k] * x[columns[k]]
    r[i] = acc
    r_prev[i] = wp.vec3d()
    p[i] = wp.vec3d()
    wp.atomic_add(norms, 0, wp.dot(b[i], b[i]))
    wp.atomic_add(norms, 1, wp.dot(acc, acc))
    wp.atomic_add(norms, 2, wp.dot(x[i], b[i] + acc))


@wp.kernel
def _fcg_dots(
    z: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.vec3d),
    r_prev: wp.array(dtype=wp.vec3d),
    it: int,
    rz: wp.array(dtype=wp.float64),
    zr: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    wp.atomic_add(rz, it, wp.dot(z[i], r[i]))
    wp.atomic_add(zr, it, wp.dot(z[i], r_prev[i]))


@wp.kernel
def _fcg_direction(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    z: wp.array(dtype=wp.vec3d),
    p_old: wp.array(dtype=wp.vec3d),
    rz: wp.array(dtype=wp.float64),
    zr: wp.array(dtype=wp.float64),
    it: int,
    p_new: wp.array(dtype=wp.vec3d),
    ap: wp.array(dtype=wp.vec3d),
    pap: wp.array(dtype=wp.float64),
):
    # p = z + beta p_old with the flexible (Polak-Ribiere) beta = z_k.(r_k - r_{k-1}) / z_{k-1}.r_{k-1},
    # and A p in the same pass (see linalg._cg_direction).
    i = wp.tid()
    beta = wp.float64(0.0)
    if it > 0:
        if rz[it - 1] > wp.float64(0.0):
            beta = (rz[it] - zr[it]) / rz[it - 1]
    acc = wp.vec3d()
    for k in range(offsets[i], offsets[i + 1]):
        j = columns[k]
        acc = acc + values[k] * (z[j] + beta * p_old[j])
    pi = z[i] + beta * p_old[i]
    p_new[i] = pi
    ap[i] = acc
    wp.atomic_add(pap, it, wp.dot(pi, acc))


@wp.kernel
def _fcg_update(
    p: wp.array(dtype=wp.vec3d),
    ap: wp.array(dtype=wp.vec3d),
    rz: wp.array(dtype=wp.float64),
    pap: wp.array(dtype=wp.float64),
    it: int,
    x: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.vec3d),
    r_prev: wp.array(dtype=wp.vec3d),
    rr: wp.array(dtype=wp.float64),
    pr: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    alpha = wp.float64(0.0)
    if pap[it] > wp.float64(0.0):
        alpha = rz[it] / pap[it]
    x[i] = x[i] + alpha * p[i]
    ri = r[i]
    r_prev[i] = ri
    wp.atomic_add(pr, it, wp.dot(p[i], ri))
    ri = ri - alpha * ap[i]
    r[i] = ri
    wp.atomic_add(rr, it, wp.dot(ri, ri))


class FlexibleCG:
    """Preconditioned CG on the device, to a relative residual |b - A x| <= tol |b|, from the
    initial guess in x (from zero instead where that guess's residual exceeds |b|).

    The preconditioner is any callable `precondition(r, z)` (z = B r, overwriting z) with B
    symmetric positive definite, or nearly so: the flexible (Polak-Ribiere) form of beta keeps
    CG converging when B varies slightly between applications (Notay 2000), as a V-cycle whose
    coarsest level runs a fixed number of CG iterations does. Fine-level 3x3 BSR systems.

    `solve(..., accept=f)` adds a second test, on the energy norm: CG tracks the energy
    q = 2 b.x - x.A x (which grows to b.A^-1 b) and, each iteration, z.r = r.B r, an estimate
    of the squared energy-norm error |x - A^-1 b|_A^2 = r.A^-1 r (for B ~ A^-1; with a V-cycle
    it underestimates by the spread of BA's spectrum). The solve then converges when the
    residual test passes and `f(rz, q)` is true, with rz and q of the iterate before the last
    update (one iteration conservative), so at least one iteration runs. A quantity b'.A^-1 b
    computed variationally from x errs by the squared energy error: this test bounds it.

    Per iteration: one preconditioner application, three fused launches (dots; direction and
    A p; update of x and r with |r|^2) and one small host read to decide whether to stop.
    `solve` returns {"iterations", "residual" (relative, |r| / |b|, of the recursively updated
    r, which `self.r` holds afterwards), "initial_residual", "energy" (q), "energy_error" (the
    last rz: an estimate of the squared energy error before the last update), "converged"}; at
    `maxiter` without passing the tests it stops with converged False, and a breakdown (z.r or
    p.Ap not positive, or |r| not finite: B or A not positive definite, or non-finite input)
    stops it the same way, with "breakdown": True.
    """

    name = "flexible_cg"
    capturable = False

    def __init__(self, n: int, device, tol: float = 1e-4, maxiter: int = 50):
        if maxiter < 1:
            raise SolverError(f"flexible cg maxiter is {maxiter}; it must be >= 1")
        if not tol > 0.0:
            raise SolverError(f"flexible cg tol is {tol}; it must be > 0")
        self.tol, self.maxiter = float(tol), int(maxiter)
        self.device = device
        self.r = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.r_prev = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.z = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.p = [wp.zeros(n, dtype=wp.vec3d, device=device), wp.zeros(n, dtype=wp.vec3d, device=device)]
        self.ap = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._norms = wp.zeros(3, dtype=wp.float64, device=device)
        self._scalars = wp.zeros((5, self.maxiter), dtype=wp.float64, device=device)

    def _start(self, A, b, x):
        self._norms.zero_()
        wp.launch(_fcg_start, dim=A.nrow, inputs=[A.offsets, A.columns, A.values, b, x],
                  outputs=[self.r, self.r_prev, self.p[0], self._norms], device=self.device)
        return (float(v) for v in self._norms.numpy())

    def solve(self, A, b, x, precondition, accept=None) -> dict:
        """Improve x (initial guess in, solution out) towards A^-1 b."""
        n, dev = A.nrow, self.device
        self._scalars.zero_()
        rz, zr, pap, rr, pr = (self._scalars[k] for k in range(5))
        p = self.p
        bb, r0, q = self._start(A, b, x)
        if np.isfinite(bb) and not r0 <= bb:  # the guess is worse than none (or not finite): start from zero
            x.zero_()
            bb, r0, q = self._start(A, b, x)
        b_norm = np.sqrt(bb)
        info = {"iterations": 0, "residual": 0.0, "initial_residual": 0.0, "energy": q, "energy_error": None, "converged": True}
        if not (np.isfinite(bb) and np.isfinite(r0)):
            info.update(residual=float("nan"), initial_residual=float("nan"), converged=False)
            return info
        if b_norm == 0.0:
            x.zero_()
            info["energy"] = 0.0
            return info
        residual = np.sqrt(r0) / b_norm
        info["initial_residual"] = info["residual"] = float(residual)
        if residual <= self.tol and accept is None:
            return info
        for it in range(self.maxiter):
            precondition(self.r, self.z)
            wp.launch(_fcg_dots, dim=n, inputs=[self.z, self.r, self.r_prev, it], outputs=[rz, zr], device=dev)
            p_old, p_new = p[it % 2], p[(it + 1) % 2]
            wp.launch(_fcg_direction, dim=n, inputs=[A.offsets, A.columns, A.values, self.z, p_old, rz, zr, it],
                      outputs=[p_new, self.ap, pap], device=dev)
            wp.launch(_fcg_update, dim=n, inputs=[p_new, self.ap, rz, pap, it], outputs=[x, self.r, self.r_prev, rr, pr], device=dev)
            s_rz, _, s_pap, s_rr, s_pr = (float(v) for v in self._scalars.numpy()[:, it])
            info["iterations"] = it + 1
            if not (s_rz > 0.0 and s_pap > 0.0 and np.isfinite(s_rr)):  # breakdown or NaN: stop, and say so
                info.update(residual=float(np.sqrt(s_rr) / b_norm) if np.isfinite(s_rr) else float("nan"), converged=False, breakdown=True)
                return info
            energy_before = q
            alpha = s_rz / s_pap
            q = q + 2.0 * alpha * s_pr - alpha * alpha * s_pap  # 2 b.x - x.A x at x + alpha p
            residual = np.sqrt(s_rr) / b_norm
            info.update(residual=float(residual), energy=q, energy_error=s_rz)
            if residual <= self.tol and (accept is None or accept(s_rz, energy_before)):
                return info
        info["converged"] = False
        return info
