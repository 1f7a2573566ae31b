"""Block-sparse kernels shared by the smoothers and solvers, for 3x3 (fine) and 12x12 (coarse) blocks.

Matrices are `warp.sparse.BsrMatrix` in their compact block-CSR form (offsets, columns, values);
these kernels read those arrays directly so a whole sweep is one launch (graph friendly).
Every kernel is declared for both block sizes up front, so nothing compiles mid-simulation.
"""

from __future__ import annotations

from typing import Any
import weakref

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError

__all__ = [
    "mat12d",
    "vec12d",
    "block_inverse_diagonal",
    "chunk_ranges",
    "row_tasks",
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
    if _is12(A):  # coarse levels: one thread per scalar row and chunk (see RowParallelCG12)
        ax = _apply12(A, x_in)
        wp.launch(_rows12_jacobi, dim=(A.nrow, 12), inputs=[dinv.view(wp.float64), b.view(wp.float64), ax, x_in.view(wp.float64),
                                                             wp.float64(omega)], outputs=[x_out.view(wp.float64)], device=A.device)
        return
    wp.launch(
        _jacobi_sweep,
        dim=A.nrow,
        inputs=[A.offsets, A.columns, A.values, dinv, b, x_in, wp.float64(omega)],
        outputs=[x_out],
        device=A.device,
    )


def residual(A, b, x, r) -> None:
    """r = b - A x."""
    if _is12(A):
        ax = _apply12(A, x)
        wp.launch(_rows12_residual, dim=(A.nrow, 12), inputs=[b.view(wp.float64), ax], outputs=[r.view(wp.float64)], device=A.device)
        return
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


# Row-parallel CG for 12-DOF blocks (the coarse levels). With one thread per block row, a
# 50-handle coarse system runs 50 threads, each through ~50 dense 12x12 blocks: 85 us per
# direction launch on an H200, most of a step (benchmarks/profile_step.py). Here one thread
# takes one scalar row of a chunk of at most CHUNK12 blocks: 12 x (rows x chunks) threads, and
# the dot products go into per-row partial sums (few atomics per address) that the next kernel
# adds up. Vectors are (n, 12) float64 views; ap alternates between two buffers so the update
# kernel can clear the one the next direction kernel accumulates into.
CHUNK12 = 8


@wp.kernel
def _rows12_matvec(task_row: wp.array(dtype=wp.int32), task_start: wp.array(dtype=wp.int32), task_end: wp.array(dtype=wp.int32),
                   columns: wp.array(dtype=wp.int32), values: wp.array3d(dtype=wp.float64), x: wp.array2d(dtype=wp.float64),
                   ax: wp.array2d(dtype=wp.float64)):
    t, r = wp.tid()
    acc = wp.float64(0.0)
    for k in range(task_start[t], task_end[t]):
        j = columns[k]
        for s in range(12):
            acc += values[k, r, s] * x[j, s]
    wp.atomic_add(ax, task_row[t], r, acc)


@wp.kernel
def _cg12_start(dinv: wp.array3d(dtype=wp.float64), b: wp.array2d(dtype=wp.float64), ax: wp.array2d(dtype=wp.float64),
                r_out: wp.array2d(dtype=wp.float64), z: wp.array2d(dtype=wp.float64), p: wp.array2d(dtype=wp.float64),
                rz_rows: wp.array2d(dtype=wp.float64)):
    # r = b - A x (A x summed by _rows12_matvec), z = M r, p = 0, rz_rows[0, i] = r_i . z_i
    i, r = wp.tid()
    zr = wp.float64(0.0)
    for s in range(12):
        zr += dinv[i, r, s] * (b[i, s] - ax[i, s])
    ri = b[i, r] - ax[i, r]
    r_out[i, r] = ri
    z[i, r] = zr
    p[i, r] = wp.float64(0.0)
    wp.atomic_add(rz_rows, 0, i, ri * zr)


@wp.kernel
def _cg12_direction(task_row: wp.array(dtype=wp.int32), task_start: wp.array(dtype=wp.int32), task_end: wp.array(dtype=wp.int32),
                    task_first: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array3d(dtype=wp.float64),
                    z: wp.array2d(dtype=wp.float64), p_old: wp.array2d(dtype=wp.float64), rz_rows: wp.array2d(dtype=wp.float64),
                    it: int, p_new: wp.array2d(dtype=wp.float64), ap: wp.array2d(dtype=wp.float64), pap_rows: wp.array2d(dtype=wp.float64)):
    # p = z + beta p_old and (A p) partial sums, as _cg_direction, one scalar row and chunk each.
    t, r = wp.tid()
    i = task_row[t]
    beta = wp.float64(0.0)
    if it > 0:
        num = wp.float64(0.0)
        den = wp.float64(0.0)
        for q in range(rz_rows.shape[1]):
            num += rz_rows[it, q]
            den += rz_rows[it - 1, q]
        beta = num / wp.max(den, wp.float64(1e-300))
    acc = wp.float64(0.0)
    for k in range(task_start[t], task_end[t]):
        j = columns[k]
        for s in range(12):
            acc += values[k, r, s] * (z[j, s] + beta * p_old[j, s])
    wp.atomic_add(ap, i, r, acc)
    pir = z[i, r] + beta * p_old[i, r]
    if task_first[t] != 0:
        p_new[i, r] = pir
    wp.atomic_add(pap_rows, it, i, pir * acc)


@wp.kernel
def _cg12_update(dinv: wp.array3d(dtype=wp.float64), p: wp.array2d(dtype=wp.float64), ap: wp.array2d(dtype=wp.float64),
                 ap_next: wp.array2d(dtype=wp.float64), rz_rows: wp.array2d(dtype=wp.float64), pap_rows: wp.array2d(dtype=wp.float64),
                 it: int, x: wp.array2d(dtype=wp.float64), r_in: wp.array2d(dtype=wp.float64), r_out: wp.array2d(dtype=wp.float64),
                 z: wp.array2d(dtype=wp.float64)):
    i, r = wp.tid()
    num = wp.float64(0.0)
    den = wp.float64(0.0)
    for q in range(rz_rows.shape[1]):
        num += rz_rows[it, q]
        den += pap_rows[it, q]
    alpha = wp.float64(0.0)
    if den > wp.float64(0.0):
        alpha = num / den
    # Every thread of row i needs all of the updated r_i to form z_i = M r_i: it recomputes the
    # 12 entries (cheap) from r_in; the residual goes to the other buffer, so nobody races.
    zr = wp.float64(0.0)
    for s in range(12):
        zr += dinv[i, r, s] * (r_in[i, s] - alpha * ap[i, s])
    ri = r_in[i, r] - alpha * ap[i, r]
    r_out[i, r] = ri
    x[i, r] = x[i, r] + alpha * p[i, r]
    z[i, r] = zr
    ap_next[i, r] = wp.float64(0.0)  # the buffer the next direction kernel accumulates into
    wp.atomic_add(rz_rows, it + 1, i, ri * zr)


@wp.kernel
def _rows12_jacobi(dinv: wp.array3d(dtype=wp.float64), b: wp.array2d(dtype=wp.float64), ax: wp.array2d(dtype=wp.float64),
                   x_in: wp.array2d(dtype=wp.float64), omega: wp.float64, x_out: wp.array2d(dtype=wp.float64)):
    i, r = wp.tid()
    acc = wp.float64(0.0)
    for s in range(12):
        acc += dinv[i, r, s] * (b[i, s] - ax[i, s])
    x_out[i, r] = x_in[i, r] + omega * acc


@wp.kernel
def _rows12_residual(b: wp.array2d(dtype=wp.float64), ax: wp.array2d(dtype=wp.float64), r_out: wp.array2d(dtype=wp.float64)):
    i, r = wp.tid()
    r_out[i, r] = b[i, r] - ax[i, r]


_SCRATCH = {}
_ROW_TASKS = weakref.WeakKeyDictionary()


def row_tasks(A):
    """(owner, start, end, first) of A's block rows cut into chunks of CHUNK12 blocks, and A's
    A x scratch, cached per matrix object: its pattern is fixed once built (a handle rebuild makes
    a new matrix, which may reuse the old one's memory, so a cache keyed by address would go
    stale). Call it when the matrix is built: computing them reads A's offsets back to the host,
    which a CUDA graph capture cannot do."""
    tasks = _ROW_TASKS.get(A)
    if tasks is None:
        if A.device.is_cuda and A.device.is_capturing:
            raise SolverError("internal: row tasks of a 12-DOF matrix first asked for during a CUDA graph capture; "
                              "call linalg.row_tasks(A) where the matrix is built")
        offsets = A.offsets.numpy()[: A.nrow + 1]
        owner, start, end = chunk_ranges(offsets, CHUNK12)
        first = (start == offsets[owner]).astype(np.int32)
        tasks = tuple(wp.array(a, dtype=wp.int32, device=A.device) for a in (owner, start, end, first))
        _ROW_TASKS[A] = tasks
        key = (A.nrow, str(A.device))
        if key not in _SCRATCH:
            _SCRATCH[key] = wp.zeros((A.nrow, 12), dtype=wp.float64, device=A.device)
    return tasks


def _apply12(A, x: wp.array) -> wp.array:
    """A x for 12x12 blocks, row-parallel, into a cached (n, 12) scratch array."""
    owner, start, end, _ = row_tasks(A)
    ax = _SCRATCH[(A.nrow, str(A.device))]
    ax.zero_()
    wp.launch(_rows12_matvec, dim=(owner.shape[0], 12), inputs=[owner, start, end, A.columns, A.values.view(wp.float64), x.view(wp.float64)],
              outputs=[ax], device=A.device)
    return ax


def _is12(A) -> bool:
    return A.values.dtype == mat12d


class RowParallelCG12:
    """`FixedIterationCG` for 12-DOF blocks with the row-parallel kernels above (same
    iterates up to rounding); three launches to start, two per iteration, graph capturable."""

    def __init__(self, n: int, device, iterations: int):
        self.iterations, self.n = iterations, n
        z2 = lambda: wp.zeros((n, 12), dtype=wp.float64, device=device)  # noqa: E731
        self.r = [z2(), z2()]
        self.z = z2()
        self.p = [z2(), z2()]
        self.ap = [z2(), z2()]
        self.rz_rows = wp.zeros((iterations + 1, n), dtype=wp.float64, device=device)
        self.pap_rows = wp.zeros((iterations, n), dtype=wp.float64, device=device)

    def solve(self, A, dinv, b, x) -> None:
        n, dev = A.nrow, A.device
        owner, start, end, first = row_tasks(A)
        tasks = owner.shape[0]
        values = A.values.view(wp.float64)
        D, b2, x2 = dinv.view(wp.float64), b.view(wp.float64), x.view(wp.float64)
        self.rz_rows.zero_()
        self.pap_rows.zero_()
        self.ap[0].zero_()
        ax = _apply12(A, x)
        wp.launch(_cg12_start, dim=(n, 12), inputs=[D, b2, ax], outputs=[self.r[0], self.z, self.p[0], self.rz_rows], device=dev)
        for it in range(self.iterations):
            p_old, p_new = self.p[it % 2], self.p[(it + 1) % 2]
            ap, ap_next = self.ap[it % 2], self.ap[(it + 1) % 2]
            wp.launch(_cg12_direction, dim=(tasks, 12), inputs=[owner, start, end, first, A.columns, values, self.z, p_old, self.rz_rows, it],
                      outputs=[p_new, ap, self.pap_rows], device=dev)
            wp.launch(_cg12_update, dim=(n, 12), inputs=[D, p_new, ap, ap_next, self.rz_rows, self.pap_rows, it, x2, self.r[it % 2]],
                      outputs=[self.r[(it + 1) % 2], self.z], device=dev)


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
