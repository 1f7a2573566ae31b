"""Dense Cholesky factorisation and solve on the Warp device: the multigrid's exact coarse solve.

The coarsest Galerkin operator is small and dense (50 handles: 600 x 600). Factoring it on the
host costs a device-to-host copy and a synchronisation every Newton iteration, and keeps the
step out of a CUDA graph; here it is factored where it lives. One thread block runs a blocked,
left-looking Cholesky with Warp's tile operations (BLOCK x BLOCK tiles: the diagonal tile by
`tile_cholesky`, the tiles below it by a triangular solve, each after subtracting the products
of the tiles already factored), then the forward and backward substitutions the same way. The
matrix is padded to a multiple of BLOCK with an identity block, so no tile needs a bounds test.

It runs on the CPU as well (Warp's tile operations have a CPU implementation): there it is as
fast as LAPACK's cho_factor for the 600 x 600 coarse matrix (18 against 17 ms on the 2-core EPYC,
idle), gives the same result on every x86-64 CPU, and starts no BLAS threads to compete with the
node's (`benchmarks/dense_cholesky.py`).

On a GPU the substitutions are the slow part: one thread block walks the tiles in turn, 0.74 ms
a solve for 600 rows on an H200, every MG-PCG iteration (80 % of its V-cycle). With
`solve="inverse"` the factorisation also forms A^-1 = L^-T L^-1 (L^-1 one block column per
thread block, then the product one tile per thread block), and a solve is one dense
matrix-vector product, each row in its own thread (docs/tradeoff.md measures both).

cuSolverDx/cuBLASDx (libmathdx) are turned off for this module: Warp's cooperative fallback
needs no link-time step, so the kernels precompile for sm_90 on a machine without a GPU, and at
these sizes the factorisation is a small part of a step (docs/tradeoff.md measures it).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError

__all__ = ["BLOCK", "METHODS", "SOLVES", "DeviceCholesky"]

wp.set_module_options({"enable_backward": False, "enable_mathdx_gemm": False, "enable_mathdx_solver": False})

BLOCK = wp.constant(32)
"""Tile edge: 32 x 32 float64 tiles (8 KiB each) keep a few in shared memory at once."""
_THREADS = 128
METHODS = ("single_block", "right_looking")
"""`factor`'s algorithms: one thread block, left-looking (one launch); or right-looking, one block
column per three launches with the trailing update spread over thread blocks."""
SOLVES = ("substitution", "inverse")
"""`solve`'s algorithms: forward and backward substitution with L (one thread block); or a product
with A^-1, formed by `factor`."""


@wp.kernel
def _bsr_to_dense(
    rows: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array3d(dtype=wp.float64),
    dense: wp.array2d(dtype=wp.float64),
    diag_max: wp.array(dtype=wp.float64),
):
    """dense[12 r + a, 12 c + b] = block k's (a, b) entry; the largest diagonal entry into diag_max."""
    tid = wp.tid()
    k = tid // 144
    a = (tid % 144) // 12
    b = tid % 12
    value = values[k, a, b]
    dense[12 * rows[k] + a, 12 * columns[k] + b] = value
    if rows[k] == columns[k] and a == b:
        wp.atomic_max(diag_max, 0, wp.abs(value))


@wp.kernel
def _shift_and_pad(n: int, relative_shift: wp.float64, diag_max: wp.array(dtype=wp.float64), dense: wp.array2d(dtype=wp.float64)):
    """Diagonal + relative_shift * max |diagonal| on the n real rows; identity on the padding."""
    i = wp.tid()
    if i < n:
        dense[i, i] = dense[i, i] + relative_shift * wp.max(diag_max[0], wp.float64(1.0e-300))
    else:
        dense[i, i] = wp.float64(1.0)


@wp.kernel
def _factor(A: wp.array2d(dtype=wp.float64), L: wp.array2d(dtype=wp.float64)):
    """L L^T = A (lower triangle of A read), A padded to a multiple of BLOCK; one thread block."""
    _i, _lane = wp.tid()
    n = A.shape[0]
    for k in range(0, n, BLOCK):
        diag = wp.tile_load(A, shape=(BLOCK, BLOCK), offset=(k, k), storage="shared")
        for j in range(0, k, BLOCK):
            l_kj = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(k, j))
            wp.tile_matmul(l_kj, wp.tile_transpose(l_kj), diag, alpha=wp.float64(-1.0))
        l_kk = wp.tile_cholesky(diag)
        wp.tile_store(L, l_kk, offset=(k, k))
        for i in range(k + BLOCK, n, BLOCK):
            below = wp.tile_load(A, shape=(BLOCK, BLOCK), offset=(i, k), storage="shared")
            for j in range(0, k, BLOCK):
                l_ij = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, j))
                l_kj = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(k, j))
                wp.tile_matmul(l_ij, wp.tile_transpose(l_kj), below, alpha=wp.float64(-1.0))
            # L_ik = A_ik L_kk^-T, i.e. L_kk L_ik^T = A_ik^T
            t = wp.tile_transpose(below)
            wp.tile_lower_solve_inplace(l_kk, t)
            wp.tile_store(L, wp.tile_transpose(t), offset=(i, k))


# Right-looking variant: one block column k per three launches, the work below and to the right
# of it spread over thread blocks (one tile each). 3 (n / BLOCK) launches, against one for
# `_factor`, whose one thread block does every tile product in turn; which wins depends on the
# size and the device (benchmarks/dense_cholesky.py measures both).


@wp.kernel
def _factor_diagonal(W: wp.array2d(dtype=wp.float64), k: int, L: wp.array2d(dtype=wp.float64)):
    _i, _lane = wp.tid()
    wp.tile_store(L, wp.tile_cholesky(wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(k, k), storage="shared")), offset=(k, k))


@wp.kernel
def _factor_panel(W: wp.array2d(dtype=wp.float64), k: int, L: wp.array2d(dtype=wp.float64)):
    """L_ik = W_ik L_kk^-T for the tile rows i below k (one per thread block)."""
    i_rel, _lane = wp.tid()
    i = k + BLOCK * (i_rel + 1)
    l_kk = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(k, k), storage="shared")
    t = wp.tile_transpose(wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(i, k), storage="shared"))
    wp.tile_lower_solve_inplace(l_kk, t)
    wp.tile_store(L, wp.tile_transpose(t), offset=(i, k))


@wp.kernel
def _update_trailing(L: wp.array2d(dtype=wp.float64), k: int, W: wp.array2d(dtype=wp.float64)):
    """W_ij -= L_ik L_jk^T for the trailing tiles on and below the diagonal (one per thread block)."""
    i_rel, j_rel, _lane = wp.tid()
    if j_rel <= i_rel:
        i = k + BLOCK * (i_rel + 1)
        j = k + BLOCK * (j_rel + 1)
        w = wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(i, j), storage="shared")
        l_jk = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(j, k))
        wp.tile_matmul(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, k)), wp.tile_transpose(l_jk), w, alpha=wp.float64(-1.0))
        wp.tile_store(W, w, offset=(i, j))


@wp.kernel
def _solve(L: wp.array2d(dtype=wp.float64), b: wp.array2d(dtype=wp.float64), y: wp.array2d(dtype=wp.float64),
           x: wp.array2d(dtype=wp.float64)):
    """x = (L L^T)^-1 b for (n, 1) columns: L y = b, then L^T x = y; one thread block."""
    _i, _lane = wp.tid()
    n = L.shape[0]
    for i in range(0, n, BLOCK):
        rhs = wp.tile_load(b, shape=(BLOCK, 1), offset=(i, 0), storage="shared")
        for j in range(0, i, BLOCK):
            wp.tile_matmul(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, j)), wp.tile_load(y, shape=(BLOCK, 1), offset=(j, 0)),
                           rhs, alpha=wp.float64(-1.0))
        wp.tile_lower_solve_inplace(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, i)), rhs)
        wp.tile_store(y, rhs, offset=(i, 0))
    for i in range(n - BLOCK, -1, -BLOCK):
        rhs = wp.tile_load(y, shape=(BLOCK, 1), offset=(i, 0), storage="shared")
        for j in range(i + BLOCK, n, BLOCK):
            l_ji = wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(j, i))
            wp.tile_matmul(wp.tile_transpose(l_ji), wp.tile_load(x, shape=(BLOCK, 1), offset=(j, 0)), rhs, alpha=wp.float64(-1.0))
        wp.tile_upper_solve_inplace(wp.tile_transpose(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, i))), rhs)
        wp.tile_store(x, rhs, offset=(i, 0))


@wp.kernel
def _invert_lower(L: wp.array2d(dtype=wp.float64), identity_column: wp.array2d(dtype=wp.float64), W: wp.array2d(dtype=wp.float64)):
    """W = L^-1, one block column j per thread block: row tile by row tile from the diagonal down,
    L_ii W_ij = E_ij - sum_{j<=k<i} L_ik W_kj (E: the identity, `identity_column` = [I; 0])."""
    c, _lane = wp.tid()
    n = L.shape[0]
    j = c * BLOCK
    for i in range(j, n, BLOCK):
        rhs = wp.tile_load(identity_column, shape=(BLOCK, BLOCK), offset=(i - j, 0), storage="shared")
        for k in range(j, i, BLOCK):
            wp.tile_matmul(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, k)), wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(k, j)),
                           rhs, alpha=wp.float64(-1.0))
        wp.tile_lower_solve_inplace(wp.tile_load(L, shape=(BLOCK, BLOCK), offset=(i, i)), rhs)
        wp.tile_store(W, rhs, offset=(i, j))


@wp.kernel
def _gram_lower(W: wp.array2d(dtype=wp.float64), inverse: wp.array2d(dtype=wp.float64)):
    """inverse = W^T W for W lower triangular, one tile (i, j) on or below the diagonal per thread
    block: the sum of W_ki^T W_kj over the row tiles k from i down, stored with its transpose."""
    ti, tj, _lane = wp.tid()
    if tj <= ti:
        n = W.shape[0]
        i = ti * BLOCK
        j = tj * BLOCK
        acc = wp.tile_zeros(shape=(BLOCK, BLOCK), dtype=wp.float64, storage="shared")
        for k in range(i, n, BLOCK):
            w_ki = wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(k, i))
            wp.tile_matmul(wp.tile_transpose(w_ki), wp.tile_load(W, shape=(BLOCK, BLOCK), offset=(k, j)), acc)
        wp.tile_store(inverse, acc, offset=(i, j))
        if tj < ti:
            wp.tile_store(inverse, wp.tile_transpose(acc), offset=(j, i))


@wp.kernel
def _apply_inverse(inverse: wp.array2d(dtype=wp.float64), n: int, b: wp.array2d(dtype=wp.float64), x: wp.array2d(dtype=wp.float64)):
    """x = A^-1 b on the n real rows, one row per thread; A^-1 is symmetric, so row i's thread reads
    column i (neighbouring threads, neighbouring addresses)."""
    i = wp.tid()
    s = wp.float64(0.0)
    for k in range(n):
        s += inverse[k, i] * b[k // 12, k % 12]
    x[i // 12, i % 12] = s


@wp.kernel
def _gather_rhs(b: wp.array2d(dtype=wp.float64), column: wp.array2d(dtype=wp.float64)):
    i, k = wp.tid()
    column[12 * i + k, 0] = b[i, k]


@wp.kernel
def _scatter_solution(column: wp.array2d(dtype=wp.float64), x: wp.array2d(dtype=wp.float64)):
    i, k = wp.tid()
    x[i, k] = column[12 * i + k, 0]


class DeviceCholesky:
    """Exact solves with a BSR matrix of 12x12 blocks, factored densely on its device.

        chol = DeviceCholesky(rows, columns, count, device)
        chol.factor(A)          # A: warp.sparse BsrMatrix (count x count blocks of 12x12)
        chol.solve(b, x)        # b, x: (count,) vec12d

    Both only launch kernels (CUDA-graph safe). `relative_shift` adds that fraction of the largest
    diagonal entry to the diagonal: handles whose free nodes do not span 3D leave the Galerkin
    operator semi-definite along affine maps U sends to zero; the shift keeps the factorisation
    defined and changes nothing that reaches the fine mesh.
    """

    def __init__(self, rows: np.ndarray, columns: np.ndarray, count: int, device, relative_shift: float = 1e-12,
                 method: str = "single_block", solve: str = "substitution"):
        if count < 1:
            raise SolverError(f"a dense Cholesky needs at least one block row, got {count}")
        if method not in METHODS:
            raise SolverError(f"dense Cholesky method is {method!r}; allowed: {', '.join(METHODS)}")
        if solve not in SOLVES:
            raise SolverError(f"dense Cholesky solve is {solve!r}; allowed: {', '.join(SOLVES)}")
        self.method = method
        self.count, self.device = int(count), device
        self.size = 12 * self.count
        """Rows of the matrix (12 per handle); `padded` rounds them up to a multiple of BLOCK."""
        self.padded = -(-self.size // BLOCK) * BLOCK
        self.relative_shift = float(relative_shift)
        self._rows = wp.array(np.asarray(rows, dtype=np.int32), dtype=wp.int32, device=device)
        self._columns = wp.array(np.asarray(columns, dtype=np.int32), dtype=wp.int32, device=device)
        self.dense = wp.zeros((self.padded, self.padded), dtype=wp.float64, device=device)
        """The shifted, padded matrix of the last `factor` (right-looking: its trailing updates)."""
        self.L = wp.zeros_like(self.dense)
        """Its lower Cholesky factor (upper triangle zero)."""
        self._diag_max = wp.zeros(1, dtype=wp.float64, device=device)
        self._b = wp.zeros((self.padded, 1), dtype=wp.float64, device=device)
        self._y = wp.zeros_like(self._b)
        self._x = wp.zeros_like(self._b)
        self.inverse = None
        """A^-1 of the shifted, padded matrix (solve "inverse" only), formed by `factor`."""
        if solve == "inverse":
            self._W = wp.zeros_like(self.dense)  # L^-1; its upper triangle stays zero
            self.inverse = wp.zeros_like(self.dense)
            self._identity_column = wp.array(np.eye(self.padded, BLOCK), dtype=wp.float64, device=device)

    def factor(self, A) -> None:
        """Factor the BSR matrix A (its pattern: the rows and columns given at construction)."""
        nnz = self._rows.shape[0]
        # The scatter writes only the pattern's blocks. L needs no clearing: every tile on and below
        # the diagonal is rewritten, those above it stay zero from the allocation.
        self.dense.zero_()
        self._diag_max.zero_()
        wp.launch(_bsr_to_dense, dim=nnz * 144, inputs=[self._rows, self._columns, A.values.view(wp.float64)],
                  outputs=[self.dense, self._diag_max], device=self.device)
        wp.launch(_shift_and_pad, dim=self.padded, inputs=[self.size, self.relative_shift, self._diag_max], outputs=[self.dense], device=self.device)
        tiles = self.padded // BLOCK
        if self.method == "single_block":
            wp.launch_tiled(_factor, dim=[1], inputs=[self.dense], outputs=[self.L], block_dim=_THREADS, device=self.device)
        else:
            self._factor_right_looking(tiles)
        if self.inverse is not None:
            wp.launch_tiled(_invert_lower, dim=[tiles], inputs=[self.L, self._identity_column], outputs=[self._W],
                            block_dim=_THREADS, device=self.device)
            wp.launch_tiled(_gram_lower, dim=[tiles, tiles], inputs=[self._W], outputs=[self.inverse], block_dim=_THREADS,
                            device=self.device)

    def _factor_right_looking(self, tiles: int) -> None:
        for c in range(tiles):  # self.dense is overwritten with the trailing updates
            k = c * BLOCK
            wp.launch_tiled(_factor_diagonal, dim=[1], inputs=[self.dense, k], outputs=[self.L], block_dim=_THREADS, device=self.device)
            below = tiles - c - 1
            if below:
                wp.launch_tiled(_factor_panel, dim=[below], inputs=[self.dense, k], outputs=[self.L], block_dim=_THREADS, device=self.device)
                wp.launch_tiled(_update_trailing, dim=[below, below], inputs=[self.L, k], outputs=[self.dense], block_dim=_THREADS,
                                device=self.device)

    def solve(self, b, x) -> None:
        """x = A^-1 b with the last factorisation; b, x: (count,) vec12d (padding rows stay zero)."""
        if self.inverse is not None:
            wp.launch(_apply_inverse, dim=self.size, inputs=[self.inverse, self.size, b.view(wp.float64)], outputs=[x.view(wp.float64)],
                      device=self.device)
            return
        wp.launch(_gather_rhs, dim=(self.count, 12), inputs=[b.view(wp.float64)], outputs=[self._b], device=self.device)
        wp.launch_tiled(_solve, dim=[1], inputs=[self.L, self._b, self._y], outputs=[self._x], block_dim=_THREADS, device=self.device)
        wp.launch(_scatter_solution, dim=(self.count, 12), inputs=[self._x], outputs=[x.view(wp.float64)], device=self.device)
