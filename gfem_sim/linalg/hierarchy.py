"""The Galerkin grid hierarchy (paper sec. 3.3), built once on the host with numpy/scipy.

Levels are written coarse-to-fine as in the paper: "50/1000/all" means 1000 handles on the first
coarse level and 50 on the second. Handles are chosen by furthest-point sampling with geodesic
distances (Dijkstra over mesh edges weighted by rest length, in whole units so that ties are
exact and go the same way on every CPU: `DISTANCE_UNIT`); every free node belongs to its
geodesically nearest handle (piecewise-constant weights w_ij in {0, 1}). Dirichlet nodes belong to
no handle: the coarse space never moves them.

`clustering="euclidean"` measures straight-line distances instead. It is a deliberate contrast,
not a recommended setting: where two parts are close in space but far apart along the body (the
prongs of the `fork` scene, a hand resting on a leg) one handle then owns nodes of both, its
affine map moves them together, and pushing one part drags the other (tests/test_locality.py).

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
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from gfem_sim.errors import SolverError

__all__ = ["CLUSTERINGS", "DISTANCE_UNIT", "CoarseLevel", "Hierarchy", "build_hierarchy", "coarser_levels", "coarsest_count",
           "edge_lengths", "furthest_point_samples", "length_graph", "level_from_gather", "make_level", "nearest_sample_exact",
           "parse_grid", "rebuild_for_damage"]

CLUSTERINGS = ("geodesic", "euclidean")
"""Distances handles are sampled and assigned by: along the mesh (the paper's) or straight-line."""

#: Unit of the sampling distances, as a fraction of the body's size. Lengths are whole numbers
#: of it, so path lengths add up exactly and equal distances are equal: on lattice meshes many
#: are, and with float lengths their last bits (which differ between CPUs, whose numpy SIMD paths
#: round differently) would choose among tied samples. Ties now go to the lowest index on any CPU.
#: 1e-6 of the size is far below any element (docs/determinism.md).
DISTANCE_UNIT = 1.0e-6


def edge_lengths(mesh, edges: np.ndarray | None = None) -> np.ndarray:
    """Rest length of each of `edges` (default: every mesh edge) in whole `DISTANCE_UNIT`s of the
    body's size (at least 1)."""
    edges = mesh.edges if edges is None else edges
    X = mesh.vertices
    return np.maximum(np.rint(np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1) / _distance_unit(X)), 1.0)


def length_graph(mesh, edges: np.ndarray | None = None) -> sps.csr_matrix:
    """Symmetric node graph over `edges` (default: every mesh edge) weighted by `edge_lengths`."""
    edges = mesh.edges if edges is None else edges
    length = edge_lengths(mesh, edges)
    n = mesh.node_count
    g = sps.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (g + g.T).tocsr()


def _distance_unit(points: np.ndarray) -> float:
    return DISTANCE_UNIT * float(np.max(points.max(axis=0) - points.min(axis=0)))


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


def nearest_sample_exact(graph: sps.csr_matrix, samples: np.ndarray) -> np.ndarray:
    """`nearest_sample` with a stated tie rule: of equally near samples, the lowest index.

    (scipy's multi-source Dijkstra gives a tie to whichever sample its heap reaches first: fixed,
    but not a rule another algorithm can reproduce.) Lengths are whole numbers, so the tie rule
    rides on the distance: one Dijkstra from a virtual source joined to sample j by length j + 1,
    over lengths (samples + 1) times longer. `reassignment.NearestSampleField` keeps the same
    numbers up to date as edges break."""
    n, S = graph.shape[0], samples.shape[0] + 1
    g = graph.tocoo()
    rows = np.concatenate([g.row, np.full(samples.shape[0], n)])
    cols = np.concatenate([g.col, samples])
    w = np.concatenate([S * g.data, np.arange(1, S, dtype=float)])
    key = dijkstra(sps.csr_matrix((w, (rows, cols)), shape=(n + 1, n + 1)), directed=True, indices=n)[:n]
    owner = np.full(n, -1, dtype=np.int64)
    reached = np.isfinite(key)
    owner[reached] = key[reached].astype(np.int64) % S - 1
    return owner


def euclidean_furthest_point_samples(points: np.ndarray, count: int, candidates: np.ndarray, start: int | None = None):
    """`furthest_point_samples` by straight-line distance between rest positions `points` (n, 3)."""
    candidates = np.asarray(candidates)
    start = int(candidates[0]) if start is None else start
    cand_points = points[candidates]
    unit = _distance_unit(points)

    def distance(p):  # in whole units, as the geodesic lengths (ties are exact)
        return np.rint(np.linalg.norm(cand_points - p, axis=1) / unit)

    dist = distance(points[start])
    samples = []
    for _ in range(count):
        k = int(np.argmax(dist))
        samples.append(int(candidates[k]))
        np.minimum(dist if len(samples) > 1 else np.full_like(dist, np.inf), distance(cand_points[k]), out=dist)
    return np.array(samples, dtype=np.int64)


def euclidean_nearest_sample(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """For every vertex, the index (into `samples`) of the nearest sample in a straight line."""
    return cKDTree(points[samples]).query(points)[1].astype(np.int64)


def _distances(clustering: str, graph: sps.csr_matrix, points: np.ndarray):
    """(sample(count, candidates), nearest(samples)) measuring `clustering` distances."""
    if clustering == "geodesic":
        return (lambda count, candidates: furthest_point_samples(graph, count, candidates),
                lambda samples: nearest_sample(graph, samples))
    if clustering == "euclidean":
        return (lambda count, candidates: euclidean_furthest_point_samples(points, count, candidates),
                lambda samples: euclidean_nearest_sample(points, samples))
    raise SolverError(f"clustering is {clustering!r}; allowed: {', '.join(CLUSTERINGS)}")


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
    clustering: str = "geodesic"
    """The distances handles were sampled and assigned by (see `CLUSTERINGS`)."""

    @property
    def handle_counts(self) -> list[int]:
        return [lvl.count for lvl in self.levels]


def _coarsen_pattern(rows, cols, handle_of, count):
    """The finer blocks that sum into coarse blocks, ordered by coarse block (row-major), then by
    finer block; and their coarse block keys (row * count + column)."""
    hr, hc = handle_of[rows], handle_of[cols]
    keep = np.flatnonzero((hr >= 0) & (hc >= 0))
    key = hr[keep].astype(np.int64) * count + hc[keep]
    order = np.argsort(key, kind="stable")
    return keep[order], key[order]


def _gather_pattern(count, blocks, keys):
    """Pattern of U^T A U from `_coarsen_pattern`'s sorted blocks and keys: (offsets, columns,
    rows, gather_offsets, gather_blocks)."""
    first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]]) if keys.size else np.zeros(0, np.int64)  # sorted: runs
    unique_keys = keys[first]
    gather_offsets = np.append(first, keys.shape[0]).astype(np.int32)
    c_rows = (unique_keys // count).astype(np.int32)
    c_cols = (unique_keys % count).astype(np.int32)
    offsets = np.zeros(count + 1, dtype=np.int32)
    np.add.at(offsets, c_rows + 1, 1)
    offsets = np.cumsum(offsets).astype(np.int32)
    return offsets, c_cols, c_rows, gather_offsets, blocks.astype(np.int32)


def _members(handle_of, count):
    valid = np.flatnonzero(handle_of >= 0)
    order = valid[np.argsort(handle_of[valid], kind="stable")]
    offsets = np.searchsorted(handle_of[order], np.arange(count + 1)).astype(np.int32)
    return offsets, order.astype(np.int32)


def make_level(count, handle_of, samples, rows, cols) -> CoarseLevel:
    """The coarse level of `count` handles (`handle_of` each finer node or handle, -1: none)
    over the finer block pattern (rows, cols)."""
    return level_from_gather(count, handle_of, samples, *_coarsen_pattern(rows, cols, handle_of, count))


def level_from_gather(count, handle_of, samples, blocks, keys) -> CoarseLevel:
    """`make_level` from the gather list already sorted (`_coarsen_pattern`'s order)."""
    offsets, c_cols, c_rows, g_off, g_blocks = _gather_pattern(count, blocks, keys)
    m_off, members = _members(handle_of, count)
    return CoarseLevel(count, handle_of.astype(np.int32), offsets, c_cols, c_rows, g_off, g_blocks, m_off, members,
                       np.asarray(samples, dtype=np.int64))


def _homogeneous(X: np.ndarray) -> np.ndarray:
    centre = X.mean(axis=0)
    size = max(float(np.abs(X - centre).max()), 1e-300)
    return np.hstack([(X - centre) / size, np.ones((X.shape[0], 1))])


def coarsest_count(counts: list[int], free_count: int, coarsening: float) -> list[int]:
    """`counts` (fine-to-coarse) with the coarsest level capped at 1/`coarsening` of the unknowns
    of the level below it (3 per free node, 12 per handle; at least one handle; 0: no cap)."""
    if not coarsening or not counts:
        return list(counts)
    below = 3 * free_count if len(counts) == 1 else 12 * counts[-2]
    return [*counts[:-1], max(1, min(counts[-1], int(below // (12 * coarsening))))]


def build_hierarchy(mesh, fixed_mask: np.ndarray, pattern, grid: str, clustering: str = "geodesic",
                    coarsening: float = 0.0) -> Hierarchy:
    """Sample handles, assign nodes, and precompute every gather map for `grid`.

    clustering: "geodesic" (the paper's) or "euclidean" (straight-line distances: a contrast that
        glues parts close in space together; see the module docstring).
    coarsening: cap the coarsest level at 1/coarsening of the unknowns below it (`coarsest_count`).
    """
    free = np.flatnonzero(~fixed_mask)
    counts = coarsest_count(parse_grid(grid, mesh.node_count), free.shape[0], coarsening)
    if counts and counts[0] > free.shape[0]:
        raise SolverError(f"grid {grid!r}: {counts[0]} handles but only {free.shape[0]} free nodes")
    sample, nearest = _distances(clustering, length_graph(mesh), mesh.vertices)
    levels = []
    finer_nodes = free  # mesh vertices representing the finer level's unknowns
    rows, cols = pattern.rows, pattern.columns
    finer_handle_vertex = None
    for count in counts:
        samples = sample(count, finer_nodes)
        owner = nearest(samples)  # per mesh vertex
        if finer_handle_vertex is None:
            handle_of = np.where(fixed_mask, -1, owner)
        else:
            handle_of = owner[finer_handle_vertex]
        level = make_level(count, handle_of, samples, rows, cols)
        levels.append(level)
        rows, cols = level.rows, level.columns
        finer_nodes = samples
        finer_handle_vertex = samples
    return Hierarchy(grid=grid, levels=levels, homogeneous=_homogeneous(mesh.vertices), clustering=clustering)


# -- cracks: keep coarse handles from gluing the two sides together ------------------------------


def _intact_graph(mesh, damaged: np.ndarray) -> sps.csr_matrix:
    """`length_graph` over intact edges only."""
    return length_graph(mesh, mesh.edges[~damaged])


def _split_by_connectivity(owner: np.ndarray, pairs: np.ndarray, items: np.ndarray, representative):
    """Split each owner's items into the connected pieces of `pairs` (edges between items).

    owner: (N,) group of each item (-1: none); pairs: (P, 2) item-item edges that hold;
    items: (N,) ids of candidate sample vertices per item; representative(piece_items) picks a
    sample vertex for a piece that lost (or never had) its sample.
    Returns (new owner per item, sample vertex per new group).
    """
    N = owner.shape[0]
    same = (owner[pairs[:, 0]] == owner[pairs[:, 1]]) & (owner[pairs[:, 0]] >= 0)
    p = pairs[same]
    g = sps.coo_matrix((np.ones(p.shape[0]), (p[:, 0], p[:, 1])), shape=(N, N))
    _, label = connected_components(g, directed=False)
    valid = owner >= 0
    key = np.where(valid, label, -1)
    pieces, new_owner_valid = np.unique(key[valid], return_inverse=True)
    new_owner = np.full(N, -1, dtype=np.int64)
    new_owner[valid] = new_owner_valid
    samples = np.empty(pieces.shape[0], dtype=np.int64)
    order = np.argsort(new_owner[valid], kind="stable")
    members = np.flatnonzero(valid)[order]
    starts = np.searchsorted(new_owner[valid][order], np.arange(pieces.shape[0] + 1))
    for k in range(pieces.shape[0]):
        samples[k] = representative(members[starts[k]:starts[k + 1]])
    return new_owner, samples


def rebuild_for_damage(hierarchy: Hierarchy, mesh, fixed_mask: np.ndarray, pattern, damaged: np.ndarray) -> Hierarchy:
    """The same handles, reassigned by geodesic distance over INTACT edges and split where a crack
    separates a handle's members, on every level.

    A handle whose members lie on both sides of a crack would move both sides with one affine map
    and glue the crack shut; after this, every handle's members are connected through intact
    edges. The furthest-point samples are kept (no full rebuild); only pieces that lost their
    sample get a new one. Nodes with no intact edge left belong to no handle: their rows hold only
    their mass, which the fine smoother solves exactly. Call it when new edges have broken.

    A "euclidean" hierarchy is reassigned by straight-line distance (its clustering is kept), but
    the split is the same: it also cuts apart handles that straddled an uncut gap.
    """
    damaged = np.asarray(damaged, bool)
    graph = _intact_graph(mesh, damaged)
    _, nearest = _distances(hierarchy.clustering, graph, mesh.vertices)
    if hierarchy.clustering == "geodesic":  # ties by a rule `reassignment.HandleReassignment` keeps too
        nearest = lambda samples: nearest_sample_exact(graph, samples)  # noqa: E731
    edges = mesh.edges[~damaged]
    degree = np.bincount(edges.ravel(), minlength=mesh.node_count)
    free = ~fixed_mask & (degree > 0)

    old = hierarchy.levels[0]
    samples = old.sample_nodes[free[old.sample_nodes]]
    owner = nearest(samples) if samples.shape[0] else np.full(mesh.node_count, -1)
    owner = np.where(free, owner, -1)
    # Free nodes no sample reaches (a fragment that broke off) get a group per fragment.
    stray = free & (owner < 0)
    if stray.any():
        _, frag = connected_components(graph, directed=False)
        owner[stray] = samples.shape[0] + np.unique(frag[stray], return_inverse=True)[1]
    sample_of_owner = dict(enumerate(samples.tolist()))

    def keep_sample(piece):
        o = owner[piece[0]]
        s = sample_of_owner.get(int(o))
        return s if s is not None and s in set(piece.tolist()) else int(piece[0])

    handle_of, level_samples = _split_by_connectivity(owner, edges, np.arange(mesh.node_count), keep_sample)
    first = make_level(level_samples.shape[0], handle_of, level_samples, pattern.rows, pattern.columns)
    levels = [first, *coarser_levels(hierarchy, first, edges, free, lambda k, samples: nearest(samples))]
    return Hierarchy(grid=hierarchy.grid, levels=levels, homogeneous=hierarchy.homogeneous, clustering=hierarchy.clustering)


def coarser_levels(hierarchy: Hierarchy, first: CoarseLevel, edges: np.ndarray, free: np.ndarray, nearest) -> list:
    """The levels below `first` after damage: group the new finer handles by the kept coarser
    samples over the intact `edges`, then split groups whose handles are not adjacent through
    them. nearest(k, samples): the owner (index into samples) of every node for level k."""
    levels = [first]
    for k, old_coarse in enumerate(hierarchy.levels[1:], 1):
        finer = levels[-1]
        coarse_samples = old_coarse.sample_nodes[free[old_coarse.sample_nodes]]
        if coarse_samples.shape[0] == 0:
            coarse_samples = finer.sample_nodes[:1]
        owner_v = nearest(k, coarse_samples)
        owner_h = owner_v[finer.sample_nodes]
        missing = owner_h < 0
        owner_h[missing] = coarse_samples.shape[0] + np.arange(int(missing.sum()))
        hf = finer.handle_of
        link = (hf[edges[:, 0]] >= 0) & (hf[edges[:, 1]] >= 0) & (hf[edges[:, 0]] != hf[edges[:, 1]])
        handle_pairs = np.unique(np.sort(np.stack([hf[edges[link, 0]], hf[edges[link, 1]]], axis=1), axis=1), axis=0)
        coarse_sample_of = dict(enumerate(coarse_samples.tolist()))

        def keep_coarse(piece, owner_h=owner_h, coarse_sample_of=coarse_sample_of, finer=finer):
            s = coarse_sample_of.get(int(owner_h[piece[0]]))
            verts = finer.sample_nodes[piece]
            return s if s is not None and s in set(verts.tolist()) else int(verts[0])

        handle_of_c, samples_c = _split_by_connectivity(owner_h, handle_pairs.reshape(-1, 2), finer.sample_nodes, keep_coarse)
        levels.append(make_level(samples_c.shape[0], handle_of_c, samples_c, finer.rows, finer.columns))
    return levels[1:]
