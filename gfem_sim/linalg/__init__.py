"""Block-sparse linear algebra on the Warp device: sparse (BSR kernels), linear_solvers (direct, PCG,
flexible CG, Jacobi), smoothers, hierarchy (the Galerkin handles, sec. 3.3) and multigrid."""
