"""Solvers by name: the one place where they are registered (scenes, the CLI and the node use it)."""

from __future__ import annotations

from gfem_sim.errors import SolverError
from gfem_sim.solvers.explicit import SolverExplicit
from gfem_sim.solvers.implicit import SolverDirect, SolverJacobi, SolverPCG
from gfem_sim.solvers.multigrid import SolverGalerkinMG

__all__ = ["SOLVERS", "make_solver"]

SOLVERS = {
    "multigrid": SolverGalerkinMG,
    "direct": SolverDirect,
    "pcg": SolverPCG,
    "jacobi": SolverJacobi,
    "explicit": SolverExplicit,
}


def make_solver(name: str, model, **options):
    """A solver by name (see `SOLVERS`); options go to its constructor."""
    if name not in SOLVERS:
        raise SolverError(f"solver is {name!r}; allowed: {', '.join(SOLVERS)}")
    return SOLVERS[name](model, **options)
