"""Loading (compiling on first use) every Warp kernel module of the library up front, with progress."""

from __future__ import annotations

import logging
import time

import warp as wp

from gfem_sim import simulation
from gfem_sim.fem import assembly, attachments, contact, elasticity, fracture, plasticity
from gfem_sim.linalg import dense_cholesky, device_cg, linear_solvers, multigrid, smoothers, sparse
from gfem_sim.solvers import explicit, implicit

__all__ = ["MODULES", "prepare_kernels"]

log = logging.getLogger("gfem")

MODULES = [elasticity, assembly, sparse, smoothers, multigrid, dense_cholesky, linear_solvers, device_cg, contact, fracture,
           attachments, plasticity, implicit, explicit, simulation]
"""The modules that declare kernels, in the order they are loaded."""


def prepare_kernels(device, modules=None) -> None:
    """Load (compiling on first use) the simulation kernels up front, saying so on stderr.

    The first run on a machine compiles each module (seconds each on `cpu`); later runs load
    them from the cache in milliseconds.
    """
    modules = modules or MODULES
    start = time.perf_counter()
    log.info("loading Warp kernels for %s (compiled once, cached in %s)", device, wp.config.kernel_cache_dir)
    for k, module in enumerate(modules, 1):
        t0 = time.perf_counter()
        wp.load_module(module, device=device)
        log.info("  %d/%d %s (%.1f s)", k, len(modules), module.__name__, time.perf_counter() - t0)
    log.debug("kernels ready in %.1f s", time.perf_counter() - start)
