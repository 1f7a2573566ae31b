"""The paper's method: backward Euler whose linear solves are the Galerkin multigrid (sec. 3.3)."""

from __future__ import annotations

from functools import cached_property

import warp as wp

from gfem_sim.linalg.hierarchy import build_hierarchy, rebuild_for_damage
from gfem_sim.linalg.mg_pcg import MultigridPCG
from gfem_sim.linalg.reassignment import HandleReassignment
from gfem_sim.linalg.multigrid import PRESETS, GalerkinMultigrid, MultigridOptions
from gfem_sim.linalg.sparse import count_nonzero
from gfem_sim.solvers.implicit import SolverImplicit
from gfem_sim.state import State

__all__ = ["SolverGalerkinMG"]


class SolverGalerkinMG(SolverImplicit):
    """The paper's method: Galerkin multigrid linear solves (grid e.g. "50/all", "50/1000/all").

    split_handles: after a step in which edges broke (stress or cuts), reassign the handles by
        geodesic distance over intact edges and split those a crack cuts through
        (`hierarchy.rebuild_for_damage`), so the coarse levels never glue a crack shut. The
        samples are kept, so this is a reassignment, not a rebuild; it runs only when the
        damage changed (a one-integer device read per step tells), and for geodesic handles
        redoes only what the broken edges reach (`reassignment.HandleReassignment`).
    options: a `MultigridOptions` or a preset name ("paper", "vcycle", "pcg"); with
        `options.tolerance` each linear solve is CG to that relative residual, preconditioned by
        one symmetric V-cycle per iteration (`linalg.mg_pcg`), counted in last_linear_iterations.
    clustering: "geodesic" (the paper's) or "euclidean", the distances handles are sampled and
        assigned by (`hierarchy.build_hierarchy`); euclidean is a contrast that lets one handle
        glue together parts that are close in space but not along the body.
    device_coarse: factor the coarsest level ("cholesky" coarse solver) with the device kernels
        (default) or, False, with LAPACK on the host (then the step is not graph-capturable).
    """

    name = "multigrid"

    def __init__(self, model, grid: str = "50/all", options: MultigridOptions | str = "paper", split_handles: bool = True,
                 clustering: str = "geodesic", device_coarse: bool = True, **kwargs):
        options = PRESETS[options] if isinstance(options, str) else options
        self.options = options
        self.base_hierarchy = self.hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, grid, clustering,
                                                               options.coarsening)
        self.split_handles = split_handles
        self.device_coarse = device_coarse
        self._damage_seen = 0
        self._version_seen = 0
        self._counter = wp.zeros(1, dtype=wp.int32, device=model.device)
        self.handle_rebuilds = 0
        super().__init__(model, self._linear_solver(model), **kwargs)

    @cached_property
    def _reassignment(self) -> HandleReassignment | None:
        """The crack path: a reassignment that redoes only what broken edges reach (geodesic
        handles), built at the first crack (its set-up is a full Dijkstra: not at start-up)."""
        model = self.model
        if not self.split_handles or self.base_hierarchy.clustering != "geodesic":
            return None
        return HandleReassignment(self.base_hierarchy, model.mesh, model.fixed_mask, model.pattern)

    def _linear_solver(self, model):
        """The paper's fixed V-cycles, or with `options.tolerance` CG preconditioned by one."""
        multigrid = GalerkinMultigrid(model, self.hierarchy, self.options, device_coarse=self.device_coarse)
        return multigrid if self.options.tolerance is None else MultigridPCG(model, multigrid)

    def notify_damage(self, state: State) -> None:
        if not self.split_handles:
            return
        # Without stress fracture only cuts change the damage, and they bump damage_version:
        # then no device read is needed (it would cost a synchronisation every step).
        if not self.model.can_break and state.damage_version == self._version_seen:
            return
        self._version_seen = state.damage_version
        count = count_nonzero(state.damage, self._counter)
        if count == self._damage_seen:
            return
        model = self.model
        damaged = state.damage.numpy() != 0
        if count == 0:  # undamaged again (a reset): the hierarchy as built
            self.hierarchy = self.base_hierarchy
        elif self._reassignment is not None:
            self.hierarchy = self._reassignment.update(damaged)
        else:
            self.hierarchy = rebuild_for_damage(self.base_hierarchy, model.mesh, model.fixed_mask, model.pattern, damaged)
        self.linear = self._linear_solver(model)
        self.graphs.clear()
        self.graphs_pending.clear()
        self._damage_seen = count
        self.handle_rebuilds += 1
