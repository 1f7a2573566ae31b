"""Multigrid-preconditioned CG: the Galerkin V-cycle as the preconditioner of CG on the fine level.

The paper's solve (`multigrid.py`) is a fixed number of V-cycles: as accurate as those cycles
happen to be. Here CG iterates to a relative residual |b - A x| <= tolerance |b| (at most
`max_iterations` iterations), each iteration preconditioned by one symmetric V-cycle
(`GalerkinMultigrid.precondition`: the same smoother and sweep count before and after the coarse
correction, so the preconditioner is symmetric positive definite and CG applies). The CG is
`device_cg.DeviceCG`: its stop test runs on the device, so with a device coarse solve (the
"cholesky" coarse solver on `cuda`, or "cg") the whole solve is captured in the step's CUDA graph.
With the "cholesky" coarse solve the preconditioner is linear; with "cg" the flexible beta of
DeviceCG tolerates the slight non-linearity.
"""

from __future__ import annotations

from gfem_sim.errors import SolverError
from gfem_sim.linalg.device_cg import DeviceCG
from gfem_sim.linalg.multigrid import GalerkinMultigrid

__all__ = ["MultigridPCG"]


class MultigridPCG:
    """A x = b by CG to `multigrid.options.tolerance`, preconditioned by `multigrid`'s V-cycle."""

    name = "multigrid_pcg"

    def __init__(self, model, multigrid: GalerkinMultigrid):
        options = multigrid.options
        if options.tolerance is None:
            raise SolverError("multigrid-preconditioned CG needs a tolerance (multigrid option `tolerance`)")
        if options.pre_sweeps < 1:
            raise SolverError(f"multigrid-preconditioned CG needs pre_sweeps >= 1, got {options.pre_sweeps}")
        self.multigrid = multigrid
        self.capturable = multigrid.capturable
        self.cg = DeviceCG(model.node_count, model.device, tol=options.tolerance, maxiter=options.max_iterations)

    def prepare(self, A) -> None:
        self.multigrid.prepare(A)

    def reset_counts(self) -> None:
        self.cg.reset_counts()

    def counts(self) -> tuple[int, bool]:
        """(CG iterations since reset_counts, whether every solve reached the tolerance): a small
        device read, after the step."""
        return self.cg.counts()

    def solve(self, A, b, x) -> None:
        sweeps = self.multigrid.options.pre_sweeps
        self.cg.solve(A, b, x, lambda r, z: self.multigrid.precondition(A, r, z, sweeps))

    @property
    def last_residual(self) -> float:
        """Relative residual |b - A x| / |b| at the end of the last solve."""
        return self.cg.last_residual()
