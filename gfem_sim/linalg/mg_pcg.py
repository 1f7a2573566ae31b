"""Multigrid-preconditioned CG: the Galerkin V-cycle as the preconditioner of CG on the fine level.

The paper's solve (`multigrid.py`) is a fixed number of V-cycles: as accurate as those cycles
happen to be. Here CG iterates to a relative residual |b - A x| <= tolerance |b| (at most
`max_iterations` iterations), each iteration preconditioned by one symmetric V-cycle
(`GalerkinMultigrid.precondition`: the same smoother and sweep count before and after the coarse
correction, so the preconditioner is symmetric positive definite and CG applies). The CG is the
project's `FlexibleCG`, whose flexible beta also tolerates a coarsest level solved by a fixed
number of CG iterations; with the "cholesky" coarse solve the preconditioner is linear.

The host reads one small column of scalars per iteration to test convergence, so this solver is
not captured in a CUDA graph; the fixed-cycle multigrid stays the capturable one.
"""

from __future__ import annotations

from gfem_sim.errors import SolverError
from gfem_sim.linalg.linear_solvers import FlexibleCG
from gfem_sim.linalg.multigrid import GalerkinMultigrid

__all__ = ["MultigridPCG"]


class MultigridPCG:
    """A x = b by CG to `multigrid.options.tolerance`, preconditioned by `multigrid`'s V-cycle."""

    name = "multigrid_pcg"
    capturable = False

    def __init__(self, model, multigrid: GalerkinMultigrid):
        options = multigrid.options
        if options.tolerance is None:
            raise SolverError("multigrid-preconditioned CG needs a tolerance (multigrid option `tolerance`)")
        if options.pre_sweeps < 1:
            raise SolverError(f"multigrid-preconditioned CG needs pre_sweeps >= 1, got {options.pre_sweeps}")
        self.multigrid = multigrid
        self.cg = FlexibleCG(model.node_count, model.device, tol=options.tolerance, maxiter=options.max_iterations)
        self.last_iterations = 0
        """CG iterations of the last solve."""
        self.last_residual = 0.0
        """Relative residual |b - A x| / |b| at the end of the last solve."""
        self.last_converged = True
        """Whether the last solve reached the tolerance within max_iterations."""

    def prepare(self, A) -> None:
        self.multigrid.prepare(A)

    def solve(self, A, b, x) -> None:
        sweeps = self.multigrid.options.pre_sweeps
        info = self.cg.solve(A, b, x, lambda r, z: self.multigrid.precondition(A, r, z, sweeps))
        self.last_iterations = info["iterations"]
        self.last_residual = info["residual"]
        self.last_converged = info["converged"]
