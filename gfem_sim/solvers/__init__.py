"""Time integrators, one contract: `solver.step(state_in, state_out, control, dt)`.

base (the `Solver` contract and what all share), implicit (backward Euler + Newton; the direct
reference, PCG and Jacobi), multigrid (the paper's Galerkin multigrid), explicit (symplectic
Euler), statics (equilibrium), registry (solvers by name).
"""

from gfem_sim.solvers.base import Solver
from gfem_sim.solvers.explicit import SolverExplicit
from gfem_sim.solvers.implicit import SolverDirect, SolverImplicit, SolverJacobi, SolverPCG
from gfem_sim.solvers.multigrid import SolverGalerkinMG
from gfem_sim.solvers.registry import SOLVERS, make_solver

__all__ = ["SOLVERS", "Solver", "SolverDirect", "SolverExplicit", "SolverGalerkinMG", "SolverImplicit", "SolverJacobi",
           "SolverPCG", "make_solver"]
