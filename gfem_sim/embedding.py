"""Points embedded in a tet mesh: a fine geometry carried by a coarser simulation mesh.

Each point gets the barycentric coordinates of the tet that contains it, so its position is a
fixed linear combination of four sim nodes, x_p = sum_a w_pa x_a: the embedding is a sparse
(points x nodes) matrix. A point outside the sim mesh (a coarse lattice sphere is a little
smaller than a fine one) takes the tet it is least outside of, with its barycentric coordinates
as they are (slightly negative: a linear extrapolation, exact for affine motions).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
from scipy.spatial import cKDTree

__all__ = ["barycentric", "embedding"]


def barycentric(vertices: np.ndarray, tets: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, 4) of points[i] in tet tets[i] (both (k, ...))."""
    a = vertices[tets[:, 0]]
    D = np.stack([vertices[tets[:, 1]] - a, vertices[tets[:, 2]] - a, vertices[tets[:, 3]] - a], axis=2)
    w = np.linalg.solve(D, (points - a)[:, :, None])[:, :, 0]
    return np.hstack([1.0 - w.sum(axis=1, keepdims=True), w])


def embedding(mesh, points: np.ndarray, candidates: int = 16) -> sps.csr_matrix:
    """(len(points), mesh.node_count) CSR matrix W with W @ x = the points moved with the mesh.

    Each point is tried against the `candidates` tets with the nearest centroids; the one whose
    smallest barycentric coordinate is largest wins (inside: all >= 0)."""
    points = np.asarray(points, np.float64)
    X, T = mesh.vertices, mesh.tets
    k = min(candidates, T.shape[0])
    _, near = cKDTree(X[T].mean(axis=1)).query(points, k=k)
    near = near.reshape(points.shape[0], k)
    best_w = np.full((points.shape[0], 4), np.nan)
    best_score = np.full(points.shape[0], -np.inf)
    best_tet = np.zeros(points.shape[0], np.int64)
    for j in range(k):
        tet = near[:, j]
        w = barycentric(X, T[tet], points)
        score = w.min(axis=1)
        better = score > best_score
        best_score[better], best_w[better], best_tet[better] = score[better], w[better], tet[better]
    rows = np.repeat(np.arange(points.shape[0]), 4)
    return sps.csr_matrix((best_w.ravel(), (rows, T[best_tet].ravel())), shape=(points.shape[0], mesh.node_count))
