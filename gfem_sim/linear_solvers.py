"""Linear solvers for the Newton systems A dx = b, all behind one small interface.

    prepare(A)        once per matrix (diagonal inverses, coarse operators, ...)
    solve(A, b, x)    x: initial guess (zero) in, solution out
    capturable        True if both only launch device work (CUDA-graph safe)

`DirectSolver` (sparse LU on the host) is the ground truth; `PCGSolver` is block-Jacobi
preconditioned CG from `warp.optim.linear`, to a tolerance or for a fixed iteration count;
`JacobiSolver` is damped block Jacobi only. The Galerkin multigrid (`multigrid.py`) has the same
interface.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spsl
import warp as wp
import warp.optim.linear as wpl

from .errors import SolverError
from .linalg import FixedIterationCG
from .smoothers import JacobiSmoother

__all__ = ["DirectSolver", "JacobiSolver", "PCGSolver", "bsr_to_scipy"]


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

