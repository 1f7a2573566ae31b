"""The Galerkin grid hierarchy (paper sec. 3.3), built once on the host with numpy/scipy.

Levels are written coarse-to-fine as in the paper: "50/1000/all" means 1000 handles on the first
coarse level and 50 on the second. Handles are chosen by furthest-point sampling with geodesic
distances (Dijkstra over mesh edges weighted by rest length); every free node belongs to its
geodesically nearest handle (piecewise-constant weights w_ij in {0, 1}). Dirichlet nodes belong to
no handle: the coarse space never moves them.

Level 1 prolongation (eq. 16-17): y_i = T_h Y_i with T_h the 3x4 affine map of handle h and
Y_i = ((X_i - c) / s, 1) the homogeneous rest position, normalised by the body's centre c and size
s for conditioning (a fixed change of basis of the same space). So U_1 has one 3x12 block per free
node, Y_i^T kron I3. Deeper levels copy a coarse handle's 12 DOF to each finer handle it owns
(I12 blocks, eq. 18).

Because every row of U has one block, U^T A U is a sum over fine blocks: coarse block (H, K)
gathers (Y_i Y_j^T) kron A_ij over fine blocks (i, j) with h(i) = H, h(j) = K. `CoarseLevel` keeps
that gather list (which fine blocks make each coarse block), so the device recomputes the coarse
operators every step with one kernel per level and no atomics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sps
from scipy.sparse.csgraph import dijkstra

from .errors import SolverError

__all__ = ["CoarseLevel", "Hierarchy", "build_hierarchy", "furthest_point_samples", "parse_grid"]


def parse_grid(grid: str, node_count: int) -> list[int]:
    """Handle counts fine-to-coarse from the paper's notation: "50/1000/all" -> [1000, 50]."""
    if not isinstance(grid, str) or not grid.strip():
        raise SolverError(f"grid must be a string like '50/all' or '50/1000/all', got {grid!r}")
    parts = [p.strip() for p in grid.split("/")]
    if parts[-1] != "all" or len(parts) < 2:
        raise SolverError(f"grid {grid!r}: must list coarse handle counts then end in '/all', e.g. '50/1000/all'")
    try:
        counts = [int(p) for p in parts[:-1]]
    except ValueError:
        raise SolverError(f"grid {grid!r}: handle counts must be integers") from None
    fine_to_coarse = counts[::-1]
    previous = node_count
    for c in fine_to_coarse:
        if c < 1:
            raise SolverError(f"grid {grid!r}: handle count {c} must be >= 1")
        if c >= previous:
            raise SolverError(
                f"grid {grid!r}: each level must be coarser than the one below it "
                f"({c} handles over {previous} {'nodes' if previous == node_count else 'handles'})"
            )
        previous = c
    return fine_to_coarse


def furthest_point_samples(graph: sps.csr_matrix, count: int, candidates: np.ndarray, start: int | None = None):
    """Furthest-point sampling of `count` vertices among `candidates` by geodesic distance.

    Deterministic: the first sample is the candidate farthest from `start` (default: the first
    candidate), then each next one is the candidate farthest from all chosen so far. A component
    that holds no sample yet is infinitely far, so every connected piece gets handles first.
    Each new sample only lowers distances within the current maximum, so Dijkstra is run with that
    limit: the cost falls as the samples fill the body.
    """
    candidates = np.asarray(candidates)
    start = int(candidates[0]) if start is None else start
    dist = dijkstra(graph, directed=False, indices=start)
    samples = []
    for _ in range(count):
        cand = dist[candidates]
        k = int(np.argmax(cand))
        s = int(candidates[k])
        samples.append(s)
        limit = cand[k] if np.isfinite(cand[k]) else np.inf
        d_new = dijkstra(graph, directed=False, indices=s, limit=limit)
        np.minimum(dist if len(samples) > 1 else np.full_like(dist, np.inf), d_new, out=dist)
    return np.array(samples, dtype=np.int64)


def nearest_sample(graph: sps.csr_matrix, samples: np.ndarray) -> np.ndarray:
    """For every vertex, the index (into `samples`) of the geodesically nearest sample (-1 if none)."""
    _, _, sources = dijkstra(graph, directed=False, indices=samples, min_only=True, return_predecessors=True)
    owner = np.full(graph.shape[0], -1, dtype=np.int64)
    reached = sources >= 0
    lookup = np.full(graph.shape[0], -1, dtype=np.int64)
    lookup[samples] = np.arange(samples.shape[0])
    owner[reached] = lookup[sources[reached]]
    return owner


@dataclass
class CoarseLevel:
    """One coarse level: its handles, block pattern, and how to build it from the level below.

    handle_of: (finer_count,) int32 handle of each finer node/handle (-1: belongs to none).
    offsets, columns, rows: block-CSR pattern (12x12 blocks) of this level's operator.
    gather_offsets, gather_blocks: coarse block k is the sum over finer blocks
        gather_blocks[gather_offsets[k]:gather_offsets[k + 1]] (weighted on level 1 by Y Y^T).
    members_offsets, members: finer nodes/handles of each handle, for restriction.
    sample_nodes: (count,) mesh vertex at the centre of each handle.
    """

    count: int
    handle_of: np.ndarray
    offsets: np.ndarray
    columns: np.ndarray
    rows: np.ndarray
    gather_offsets: np.ndarray
    gather_blocks: np.ndarray
    members_offsets: np.ndarray
    members: np.ndarray
    sample_nodes: np.ndarray

    @property
    def nnz(self) -> int:
        return int(self.columns.shape[0])


@dataclass
class Hierarchy:
    grid: str
    levels: list[CoarseLevel]
    """Coarse levels fine-to-coarse (levels[0] is level 2 of the paper, the first coarse one)."""
    homogeneous: np.ndarray
    """Y_i = ((X_i - c)/s, 1) of every mesh node, shape (node_count, 4)."""

    @property
    def handle_counts(self) -> list[int]:
        return [lvl.count for lvl in self.levels]


def _coarsen_pattern(rows, cols, handle_of, count):
    """Pattern of U^T A U and, for each coarse block, the finer blocks that sum into it."""
    hr, hc = handle_of[rows], handle_of[cols]
    keep = np.flatnonzero((hr >= 0) & (hc >= 0))
    key = hr[keep].astype(np.int64) * count + hc[keep]
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    unique_keys, first = np.unique(key_sorted, return_index=True)
    gather_offsets = np.append(first, key_sorted.shape[0]).astype(np.int32)
    gather_blocks = keep[order].astype(np.int32)
    c_rows = (unique_keys // count).astype(np.int32)
    c_cols = (unique_keys % count).astype(np.int32)
    offsets = np.zeros(count + 1, dtype=np.int32)
    np.add.at(offsets, c_rows + 1, 1)
    offsets = np.cumsum(offsets).astype(np.int32)
    return offsets, c_cols, c_rows, gather_offsets, gather_blocks


def _members(handle_of, count):
    valid = np.flatnonzero(handle_of >= 0)
    order = valid[np.argsort(handle_of[valid], kind="stable")]
    offsets = np.searchsorted(handle_of[order], np.arange(count + 1)).astype(np.int32)
    return offsets, order.astype(np.int32)


def build_hierarchy(mesh, fixed_mask: np.ndarray, pattern, grid: str) -> Hierarchy:
    """Sample handles, assign nodes, and precompute every gather map for `grid`."""
    counts = parse_grid(grid, mesh.node_count)
    free = np.flatnonzero(~fixed_mask)
    if counts and counts[0] > free.shape[0]:
        raise SolverError(f"grid {grid!r}: {counts[0]} handles but only {free.shape[0]} free nodes")
    graph = mesh.node_adjacency
    X = mesh.vertices
    centre = X.mean(axis=0)
    size = max(float(np.abs(X - centre).max()), 1e-300)
    homogeneous = np.hstack([(X - centre) / size, np.ones((X.shape[0], 1))])

    levels = []
    finer_nodes = free  # mesh vertices representing the finer level's unknowns
    rows, cols = pattern.rows, pattern.columns
    finer_handle_vertex = None
    for count in counts:
        samples = furthest_point_samples(graph, count, finer_nodes)
        owner = nearest_sample(graph, samples)  # per mesh vertex
        if finer_handle_vertex is None:
            handle_of = np.where(fixed_mask, -1, owner).astype(np.int32)
        else:
            handle_of = owner[finer_handle_vertex].astype(np.int32)
        offsets, c_cols, c_rows, g_off, g_blocks = _coarsen_pattern(rows, cols, handle_of, count)
        m_off, members = _members(handle_of, count)
        levels.append(
            CoarseLevel(count, handle_of, offsets, c_cols, c_rows, g_off, g_blocks, m_off, members, samples)
        )
        rows, cols = c_rows, c_cols
        finer_nodes = samples
        finer_handle_vertex = samples
    return Hierarchy(grid=grid, levels=levels, homogeneous=homogeneous)
