"""Block-sparse kernels shared by the smoothers and solvers, for 3x3 (fine) and 12x12 (coarse) blocks.

Matrices are `warp.sparse.BsrMatrix` in their compact block-CSR form (offsets, columns, values);
these kernels read those arrays directly so a whole sweep is one launch (graph friendly).
Every kernel is declared for both block sizes up front, so nothing compiles mid-simulation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp

__all__ = [
    "mat12d",
    "vec12d",
    "block_inverse_diagonal",
    "chunk_ranges",
    "FixedIterationCG",
    "count_nonzero",
    "dot",
    "jacobi_sweep",
    "matvec",
    "residual",
]

vec12d = wp.types.vector(12, wp.float64)
mat12d = wp.types.matrix(shape=(12, 12), dtype=wp.float64)


@wp.func
def inverse_spd12(A: mat12d):
    """(Pseudo-)inverse of a symmetric positive semi-definite 12x12 block by Cholesky.

    A handle whose free nodes do not span 3D (a few nodes next to a Dirichlet region) has a
    singular block: the affine maps that vanish on its nodes. For a PSD matrix a vanishing pivot
    comes with a vanishing column below it, so such a direction is simply skipped (its row of
    L^-1 is zeroed): the result acts as the pseudo-inverse on those directions, which U maps to
    zero on the fine mesh anyway.
    """
    L = mat12d()
    skip = vec12d()
    for j in range(12):
        s = A[j, j]
        for k in range(j):
            s = s - L[j, k] * L[j, k]
        if s <= wp.float64(1.0e-12) * wp.abs(A[j, j]) or s <= wp.float64(0.0):
            skip[j] = wp.float64(1.0)
            L[j, j] = wp.float64(1.0)
        else:
            d = wp.sqrt(s)
            L[j, j] = d
            for i in range(j + 1, 12):
                t = A[i, j]
                for k in range(j):
                    t = t - L[i, k] * L[j, k]
                L[i, j] = t / d
    # Rows of L^-1 by forward substitution, then A^-1 = L^-T L^-1 over the kept pivots.
    Li = mat12d()
    for c in range(12):
        for i in range(c, 12):
            t = wp.float64(0.0)
            if i == c:
                t = wp.float64(1.0)
            for k in range(c, i):
                t = t - L[i, k] * Li[k, c]
            Li[i, c] = t / L[i, i]
    inv = mat12d()
    for i in range(12):
        for j in range(i, 12):
            t = wp.float64(0.0)
            for k in range(j, 12):
                if skip[k] == wp.float64(0.0):
                    t = t + Li[k, i] * Li[k, j]
            inv[i, j] = t
            inv[j, i] = t
    return inv


@wp.kernel
def _invert_diagonal3(values: wp.array(dtype=wp.mat33d), diag_index: wp.array(dtype=wp.int32), dinv: wp.array(dtype=wp.mat33d)):
    i = wp.tid()
    dinv[i] = wp.inverse(values[diag_index[i]])


@wp.kernel
def _invert_diagonal12(values: wp.array(dtype=mat12d), diag_index: wp.array(dtype=wp.int32), dinv: wp.array(dtype=mat12d)):
    i = wp.tid()
    dinv[i] = inverse_spd12(values[diag_index[i]])


@wp.func
def _offdiagonal_row_norm(offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=Any), i: int):
    # sum over j != i of |A_ij|_F (an upper bound of each block's spectral norm)
    acc = wp.float64(0.0)
    for k in range(offsets[i], offsets[i + 1]):
        if columns[k] != i:
            acc = acc + wp.sqrt(wp.ddot(values[k], values[k]))
    return acc


@wp.kernel
def _invert_l1_diagonal3(offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.mat33d),
                         diag_index: wp.array(dtype=wp.int32), dinv: wp.array(dtype=wp.mat33d)):
    i = wp.tid()
    s = _offdiagonal_row_norm(offsets, columns, values, i)
    dinv[i] = wp.inverse(values[diag_index[i]] + s * wp.identity(3, dtype=wp.float64))


@wp.kernel
def _invert_l1_diagonal12(offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=mat12d),
                          diag_index: wp.array(dtype=wp.int32), dinv: wp.array(dtype=mat12d)):
    i = wp.tid()
    s = _offdiagonal_row_norm(offsets, columns, values, i)
    D = values[diag_index[i]]
    for k in range(12):
        D[k, k] = D[k, k] + s
    dinv[i] = inverse_spd12(D)


def block_inverse_diagonal(A, diag_index: wp.array, dinv: wp.array, l1: bool = False) -> None:
    """dinv[i] = inverse of the diagonal block of row i of the BSR matrix A.

    l1: invert D_i + sum_{j != i} |A_ij| I instead (l1-Jacobi, Baker et al. 2011). That diagonal
    dominates A (D_l1 - A is positive semi-definite), so the eigenvalues of D_l1^-1 A lie in
    (0, 1]: a Jacobi sweep never overshoots. A time stepper needs that (see smoothers.py).
    """
    if l1:
        kernel = _invert_l1_diagonal3 if A.block_shape == (3, 3) else _invert_l1_diagonal12
        wp.launch(kernel, dim=A.nrow, inputs=[A.offsets, A.columns, A.values, diag_index], outputs=[dinv], device=A.device)
        return
    kernel = _invert_diagonal3 if A.block_shape == (3, 3) else _invert_diagonal12
    wp.launch(kernel, dim=A.nrow, inputs=[A.values, diag_index], outputs=[dinv], device=A.device)


@wp.kernel
def _jacobi_sweep(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=Any),
    dinv: wp.array(dtype=Any),
    b: wp.array(dtype=Any),
    x_in: wp.array(dtype=Any),
    omega: wp.float64,
    x_out: wp.array(dtype=Any),
):
    i = wp.tid()
    r = b[i]
    for k in range(offsets[i], offsets[i + 1]):
        r = r - values[k] * x_in[columns[k]]
    x_out[i] = x_in[i] + omega * (dinv[i] * r)


@wp.kernel
def _residual(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=Any),
    b: wp.array(dtype=Any),
    x: wp.array(dtype=Any),
    r: wp.array(dtype=Any),
):
    i = wp.tid()
    acc = b[i]
    for k in range(offsets[i], offsets[i + 1]):
        acc = acc - values[k] * x[columns[k]]
    r[i] = acc


@wp.kernel
def _matvec(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=Any),
    x: wp.array(dtype=Any),
    y: wp.array(dtype=Any),
):
    i = wp.tid()
    acc = y.dtype(0.0)
    for k in range(offsets[i], offsets[i + 1]):
        acc = acc + values[k] * x[columns[k]]
    y[i] = acc


@wp.kernel
def _dot(a: wp.array(dtype=Any), b: wp.array(dtype=Any), out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    wp.atomic_add(out, 0, wp.dot(a[i], b[i]))


@wp.kernel
def _cg_start(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=Any),
    dinv: wp.array(dtype=Any),
    b: wp.array(dtype=Any),
    x: wp.array(dtype=Any),
    r: wp.array(dtype=Any),
    z: wp.array(dtype=Any),
    p: wp.array(dtype=Any),
    rz: wp.array(dtype=wp.float64),
):
    # r = b - A x, z = M r, p = 0 (so the first direction is z), rz[0] = r.z
    i = wp.tid()
    acc = b[i]
    for k in range(offsets[i], offsets[i + 1]):
        acc = acc - values[k] * x[columns[k]]
    r[i] = acc
    zi = dinv[i] * acc
    z[i] = zi
    p[i] = p.dtype(0.0)
    wp.atomic_add(rz, 0, wp.dot(acc, zi))


@wp.kernel
def _cg_direction(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=Any),
    z: wp.array(dtype=Any),
    p_old: wp.array(dtype=Any),
    rz: wp.array(dtype=wp.float64),
    it: int,
    p_new: wp.array(dtype=Any),
    ap: wp.array(dtype=Any),
    pap: wp.array(dtype=wp.float64),
):
    # p = z + beta p_old and Ap = A p in one pass: A p_j is formed from z_j and p_old_j, which
    # this kernel only reads, so no grid-wide barrier is needed between the two.
    i = wp.tid()
    beta = wp.float64(0.0)
    if it > 0:
        beta = rz[it] / wp.max(rz[it - 1], wp.float64(1e-300))
    acc = ap.dtype(0.0)
    for k in range(offsets[i], offsets[i + 1]):
        j = columns[k]
        acc = acc + values[k] * (z[j] + beta * p_old[j])
    pi = z[i] + beta * p_old[i]
    p_new[i] = pi
    ap[i] = acc
    wp.atomic_add(pap, it, wp.dot(pi, acc))


@wp.kernel
def _cg_update(
    dinv: wp.array(dtype=Any),
    p: wp.array(dtype=Any),
    ap: wp.array(dtype=Any),
    rz: wp.array(dtype=wp.float64),
    pap: wp.array(dtype=wp.float64),
    it: int,
    x: wp.array(dtype=Any),
    r: wp.array(dtype=Any),
    z: wp.array(dtype=Any),
):
    i = wp.tid()
    denom = pap[it]
    alpha = wp.float64(0.0)
    if denom > wp.float64(0.0):
        alpha = rz[it] / denom
    x[i] = x[i] + alpha * p[i]
    ri = r[i] - alpha * ap[i]
    r[i] = ri
    zi = dinv[i] * ri
    z[i] = zi
    wp.atomic_add(rz, it + 1, wp.dot(ri, zi))


for _V, _M in ((wp.vec3d, wp.mat33d), (vec12d, mat12d)):
    _a = wp.array
    wp.overload(_jacobi_sweep, [_a(dtype=wp.int32), _a(dtype=wp.int32), _a(dtype=_M), _a(dtype=_M), _a(dtype=_V), _a(dtype=_V), wp.float64, _a(dtype=_V)])
    wp.overload(_residual, [_a(dtype=wp.int32), _a(dtype=wp.int32), _a(dtype=_M), _a(dtype=_V), _a(dtype=_V), _a(dtype=_V)])
    wp.overload(_matvec, [_a(dtype=wp.int32), _a(dtype=wp.int32), _a(dtype=_M), _a(dtype=_V), _a(dtype=_V)])
    wp.overload(_dot, [_a(dtype=_V), _a(dtype=_V), _a(dtype=wp.float64)])
    _f = _a(dtype=wp.float64)
    _i = _a(dtype=wp.int32)
    wp.overload(_cg_start, [_i, _i, _a(dtype=_M), _a(dtype=_M), _a(dtype=_V), _a(dtype=_V), _a(dtype=_V), _a(dtype=_V), _a(dtype=_V), _f])
    wp.overload(_cg_direction, [_i, _i, _a(dtype=_M), _a(dtype=_V), _a(dtype=_V), _f, int, _a(dtype=_V), _a(dtype=_V), _f])
    wp.overload(_cg_update, [_a(dtype=_M), _a(dtype=_V), _a(dtype=_V), _f, _f, int, _a(dtype=_V), _a(dtype=_V), _a(dtype=_V)])


def jacobi_sweep(A, dinv, b, x_in, x_out, omega: float) -> None:
    """x_out = x_in + omega D^-1 (b - A x_in): one damped block-Jacobi sweep."""
    wp.launch(
        _jacobi_sweep,
        dim=A.nrow,
        inputs=[A.offsets, A.columns, A.values, dinv, b, x_in, wp.float64(omega)],
        outputs=[x_out],
        device=A.device,
    )


def residual(A, b, x, r) -> None:
    """r = b - A x."""
    wp.launch(_residual, dim=A.nrow, inputs=[A.offsets, A.columns, A.values, b, x], outputs=[r], device=A.device)


def matvec(A, x, y) -> None:
    """y = A x."""
    wp.launch(_matvec, dim=A.nrow, inputs=[A.offsets, A.columns, A.values, x], outputs=[y], device=A.device)


def dot(a: wp.array, b: wp.array, out: wp.array) -> None:
    """out[0] = a . b (out is zeroed first); stays on the device, so it can be graph-captured."""
    out.zero_()
    wp.launch(_dot, dim=a.shape[0], inputs=[a, b], outputs=[out], device=a.device)


@wp.kernel
def _count_nonzero(values: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
    if values[wp.tid()] != 0:
        wp.atomic_add(out, 0, 1)


def count_nonzero(values: wp.array, out: wp.array) -> int:
    """Number of non-zero entries of an int32 array (reads back one int, not the array)."""
    out.zero_()
    wp.launch(_count_nonzero, dim=values.shape[0], inputs=[values], outputs=[out], device=values.device)
    return int(out.numpy()[0])


class FixedIterationCG:
    """Block-Jacobi preconditioned CG for exactly `iterations` iterations, two launches each.

    Hand-written rather than `warp.optim.linear.cg` for speed: in a CUDA graph every launch costs
    ~2 us on an H100 whatever its size, and Warp's general CG spends about 8 launches per
    iteration on a 600-unknown coarse system; fusing the direction update into the matrix-vector
    product (see `_cg_direction`) and the residual update into the preconditioner leaves two.
    No host synchronisation: graph capturable. (benchmarks/bench_coarse_cg.py compares the two.)
    """

    def __init__(self, n: int, vec, device, iterations: int):
        self.iterations = iterations
        self.r = wp.zeros(n, dtype=vec, device=device)
        self.z = wp.zeros(n, dtype=vec, device=device)
        self.p = [wp.zeros(n, dtype=vec, device=device), wp.zeros(n, dtype=vec, device=device)]
        self.ap = wp.zeros(n, dtype=vec, device=device)
        self.rz = wp.zeros(iterations + 1, dtype=wp.float64, device=device)
        """r.z before each iteration (rz[k] for iteration k); rz[-1] is the final one."""
        self.pap = wp.zeros(iterations, dtype=wp.float64, device=device)

    def solve(self, A, dinv, b, x) -> None:
        """Improve x towards A^-1 b (x: initial guess in, solution out)."""
        n, dev = A.nrow, A.device
        self.rz.zero_()
        self.pap.zero_()
        p = self.p
        wp.launch(_cg_start, dim=n, inputs=[A.offsets, A.columns, A.values, dinv, b, x], outputs=[self.r, self.z, p[0], self.rz], device=dev)
        for it in range(self.iterations):
            p_old, p_new = p[it % 2], p[(it + 1) % 2]
            wp.launch(_cg_direction, dim=n, inputs=[A.offsets, A.columns, A.values, self.z, p_old, self.rz, it], outputs=[p_new, self.ap, self.pap], device=dev)
            wp.launch(_cg_update, dim=n, inputs=[dinv, p_new, self.ap, self.rz, self.pap, it], outputs=[x, self.r, self.z], device=dev)


def chunk_ranges(offsets: np.ndarray, chunk: int):
    """Split each range [offsets[k], offsets[k+1]) into pieces of at most `chunk` entries.

    Returns (owner, start, end) int32 arrays, one entry per piece. Reductions over long ranges
    (a coarse block gathering hundreds of fine blocks) then run as many short partial sums
    combined by atomics, instead of a few long serial loops: the GPU needs the parallelism.
    """
    lengths = np.diff(offsets)
    pieces = np.maximum((lengths + chunk - 1) // chunk, 0)
    owner = np.repeat(np.arange(lengths.shape[0]), pieces)
    first_piece = np.concatenate([[0], np.cumsum(pieces)[:-1]])
    index_in_owner = np.arange(owner.shape[0]) - np.repeat(first_piece, pieces)
    start = offsets[owner] + index_in_owner * chunk
    end = np.minimum(start + chunk, offsets[owner + 1])
    return owner.astype(np.int32), start.astype(np.int32), end.astype(np.int32)
