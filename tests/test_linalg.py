"""Block kernels: 12x12 (pseudo-)inverse, the fused fixed-iteration CG, chunked ranges."""

import numpy as np
import pytest
import scipy.sparse as sps
import warp as wp
import warp.sparse as wps

from gfem_sim.linalg import sparse as linalg
from gfem_sim.linalg.sparse import mat12d, vec12d


def _bsr(dense, bs, device):
    n = dense.shape[0] // bs
    blocks = sps.bsr_matrix(dense, blocksize=(bs, bs))
    blocks.sort_indices()
    rows = np.repeat(np.arange(n), np.diff(blocks.indptr)).astype(np.int32)
    A = wps.bsr_zeros(n, n, mat12d if bs == 12 else wp.mat33d, device=device)
    wps.bsr_set_from_triplets(A, wp.array(rows, dtype=wp.int32, device=device), wp.array(blocks.indices.astype(np.int32), dtype=wp.int32, device=device),
                              wp.array(blocks.data, dtype=A.values.dtype, device=device), prune_numerical_zeros=False)
    diag = np.flatnonzero(rows == blocks.indices).astype(np.int32)
    return A, wp.array(diag, dtype=wp.int32, device=device)


def test_inverse_spd12_and_its_pseudo_inverse_on_singular_blocks(device, rng):
    q = rng.standard_normal((12, 12))
    spd = q @ q.T + 12 * np.eye(12)
    low = rng.standard_normal((12, 7))
    singular = low @ low.T  # rank 7: a handle whose nodes do not span the affine maps
    A, diag = _bsr(np.kron(np.eye(2), np.eye(12)) * 0 + sps.block_diag([spd, singular]).toarray(), 12, device)
    dinv = wp.zeros(2, dtype=mat12d, device=device)
    linalg.block_inverse_diagonal(A, diag, dinv)
    inv = dinv.numpy()
    assert np.allclose(inv[0], np.linalg.inv(spd), rtol=1e-10, atol=1e-12)
    # On the range of the singular block it inverts: singular @ inv @ singular == singular.
    assert np.allclose(singular @ inv[1] @ singular, singular, atol=1e-8 * np.abs(singular).max())
    assert np.allclose(inv[1], inv[1].T)


def _numpy_pcg(A, Minv, b, iterations):
    x = np.zeros_like(b)
    r = b.copy()
    z = Minv @ r
    p = z.copy()
    rz = r @ z
    for _ in range(iterations):
        ap = A @ p
        alpha = rz / (p @ ap)
        x += alpha * p
        r -= alpha * ap
        z = Minv @ r
        rz, rz_old = r @ z, rz
        p = z + (rz / rz_old) * p
    return x


@pytest.mark.parametrize("bs,vec", [(3, wp.vec3d), (12, vec12d)])
def test_fixed_iteration_cg_follows_textbook_pcg(device, rng, bs, vec):
    n = 6
    dense = sps.random(n * bs, n * bs, density=0.2, random_state=1).toarray()
    A_np = dense @ dense.T + np.eye(n * bs) * 0.5
    A, diag = _bsr(A_np, bs, device)
    dinv = wp.zeros(n, dtype=A.values.dtype, device=device)
    linalg.block_inverse_diagonal(A, diag, dinv)
    Minv = sps.block_diag(list(dinv.numpy())).toarray()
    b_np = rng.standard_normal(n * bs)
    for iterations in (1, 5, 12):
        cg = linalg.FixedIterationCG(n, vec, device, iterations)
        x = wp.zeros(n, dtype=vec, device=device)
        cg.solve(A, dinv, wp.array(b_np.reshape(n, bs), dtype=vec, device=device), x)
        ref = _numpy_pcg(A_np, Minv, b_np, iterations)
        assert np.allclose(x.numpy().ravel(), ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    # n*bs iterations of exact-arithmetic CG solve the system; in float64 it is close.
    cg = linalg.FixedIterationCG(n, vec, device, 3 * n * bs)
    x = wp.zeros(n, dtype=vec, device=device)
    cg.solve(A, dinv, wp.array(b_np.reshape(n, bs), dtype=vec, device=device), x)
    assert np.allclose(x.numpy().ravel(), np.linalg.solve(A_np, b_np), rtol=1e-8)


def test_chunk_ranges_cover_each_range_exactly():
    offsets = np.array([0, 0, 5, 70, 71, 200])
    owner, start, end = linalg.chunk_ranges(offsets, 32)
    assert np.all(end - start <= 32) and np.all(end > start)
    for k in range(offsets.shape[0] - 1):
        pieces = [(s, e) for o, s, e in zip(owner, start, end) if o == k]
        covered = [i for s, e in pieces for i in range(s, e)]
        assert covered == list(range(offsets[k], offsets[k + 1]))


def test_row_parallel_12_dof_kernels_follow_textbook_pcg_and_jacobi(device, rng):
    """The coarse levels' row-parallel kernels (one thread per scalar row and chunk of at most
    CHUNK12 blocks) on a matrix whose rows are longer than a chunk, so rows are split."""
    n, bs = 20, 12
    pattern = np.kron(rng.random((n, n)) < 0.6, np.ones((bs, bs)))  # ~12 blocks a row > CHUNK12 = 8
    dense = sps.random(n * bs, n * bs, density=0.3, random_state=2).toarray() * pattern
    A_np = dense @ dense.T + np.eye(n * bs)
    A, diag = _bsr(A_np, bs, device)
    owner, start, end, first = (t.numpy() for t in linalg.row_tasks(A))
    assert (end - start).max() <= linalg.CHUNK12 and owner.shape[0] > n  # some rows are split
    dinv = wp.zeros(n, dtype=mat12d, device=device)
    linalg.block_inverse_diagonal(A, diag, dinv)
    Minv = sps.block_diag(list(dinv.numpy())).toarray()
    b_np = rng.standard_normal(n * bs)
    b = wp.array(b_np.reshape(n, bs), dtype=vec12d, device=device)
    for iterations in (1, 5, 12):
        x = wp.zeros(n, dtype=vec12d, device=device)
        linalg.RowParallelCG12(n, device, iterations).solve(A, dinv, b, x)
        ref = _numpy_pcg(A_np, Minv, b_np, iterations)
        assert np.allclose(x.numpy().ravel(), ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    x0_np = rng.standard_normal(n * bs)
    x0 = wp.array(x0_np.reshape(n, bs), dtype=vec12d, device=device)
    r = wp.zeros(n, dtype=vec12d, device=device)
    linalg.residual(A, b, x0, r)
    assert np.allclose(r.numpy().ravel(), b_np - A_np @ x0_np, rtol=1e-10, atol=1e-10 * np.abs(b_np).max())
    x1 = wp.zeros(n, dtype=vec12d, device=device)
    linalg.jacobi_sweep(A, dinv, b, x0, x1, 0.7)
    assert np.allclose(x1.numpy().ravel(), x0_np + 0.7 * Minv @ (b_np - A_np @ x0_np), rtol=1e-10, atol=1e-10)
