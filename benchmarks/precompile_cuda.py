"""Compile gfem's Warp modules for sm_90 (H100/H200) ahead of time into the kernel cache.

Runs on a machine without a GPU (Warp ships NVRTC); the GPU job then loads the cached cubins
instead of compiling them on the leased device.  Usage: python -m benchmarks.precompile_cuda
"""

import sys
import time

import warp as wp

import gfem_sim  # noqa: F401  -- configures the kernel cache before the modules below
from gfem_sim import assembly, contact, elasticity, fracture, linalg, linear_solvers, multigrid, smoothers

for module in (elasticity, assembly, linalg, smoothers, multigrid, linear_solvers, contact, fracture):
    t = time.perf_counter()
    paths = wp.compile_aot_module(module, arch=90)
    print(f"{module.__name__}: {time.perf_counter() - t:.1f} s -> {[p.name for p in paths]}", file=sys.stderr, flush=True)
