"""Handles reassigned after a crack by repairing what the crack changed, not by starting over.

`hierarchy.rebuild_for_damage` is the definition: every free node belongs to its geodesically
nearest kept sample over intact edges (ties to the lowest sample), each handle is split into the
pieces its members form through intact edges, and the pieces are numbered by their lowest node.
Its cost is a multi-source Dijkstra over the whole mesh, a connected-components pass and a sort of
every fine block, each time an edge breaks: 0.1-0.3 s at 30k nodes on a CPU, a felt hitch.

`HandleReassignment` keeps what those passes found and, when edges break, redoes them only where
the broken edges reach (issue 17), giving the same hierarchy, array for array (tests/test_reassignment.py):

- Distances only grow when edges are removed, so a node's nearest sample can change only if its
  shortest path used a broken edge: the nodes below a broken edge of the shortest-path forest.
  Their distances are recomputed by a Dijkstra over them alone, started from the untouched nodes
  around them (exact: integer lengths, `hierarchy.DISTANCE_UNIT`).
- A handle's pieces can change only where a node joined or left it or one of its edges broke:
  only those handles are split again.
- The level's gather map (which fine blocks make each coarse block) keeps its order for the
  blocks whose handles did not change (pieces are numbered in the same order as before), so the
  changed blocks are taken out and merged back in at their sorted places, with no full sort.

Deeper levels (grids like "50/1000/all") group handles, a few thousand at most; they are
regrouped as `rebuild_for_damage` does, from this level's handles and a repaired nearest-sample
field of their own.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
from scipy.sparse.csgraph import connected_components, dijkstra

from gfem_sim.errors import SolverError
from gfem_sim.linalg.hierarchy import (CoarseLevel, Hierarchy, coarser_levels, level_from_gather, make_level,
                                       edge_lengths, length_graph, nearest_sample_exact)

__all__ = ["HandleReassignment", "NearestSampleField"]


class NearestSampleField:
    """Every node's nearest sample over the intact edges, kept up to date as edges break.

    Distances are encoded with their tie rule as one exact number per node,
    key = S * length + (sample + 1) with S = samples + 1: the smallest key is the nearest sample,
    ties to the lowest. One Dijkstra from a virtual source joined to sample j by an edge of
    length j + 1, over edges S times their length, gives every key and a shortest-path forest.
    """

    def __init__(self, samples: np.ndarray, edges: np.ndarray, lengths: np.ndarray, node_count: int):
        self.samples = np.asarray(samples, np.int64)
        self.scale = float(self.samples.shape[0] + 1)
        n = node_count
        S = self.scale
        rows = np.concatenate([edges[:, 0], edges[:, 1], np.full(self.samples.shape[0], n)])
        cols = np.concatenate([edges[:, 1], edges[:, 0], self.samples])
        w = np.concatenate([S * lengths, S * lengths, np.arange(1, self.samples.shape[0] + 1, dtype=float)])
        graph = sps.csr_matrix((w, (rows, cols)), shape=(n + 1, n + 1))
        key, pred = dijkstra(graph, directed=True, indices=n, return_predecessors=True)
        self.key, self.pred = key[:n], pred[:n].astype(np.int64)  # pred n: a sample; < 0: unreached
        self.node_count = n

    def owner(self) -> np.ndarray:
        """(n,) index into `samples` of each node's nearest sample, -1 where none reaches."""
        out = np.full(self.node_count, -1, np.int64)
        reached = np.isfinite(self.key)
        out[reached] = self.key[reached].astype(np.int64) % int(self.scale) - 1
        return out

    def remove_edges(self, broken: np.ndarray, edges: np.ndarray, lengths: np.ndarray, intact: np.ndarray) -> np.ndarray:
        """Repair after `broken` (k, 2) edges went (`edges`/`lengths` all of them, `intact` the
        mask after the break). Returns the nodes whose distance was recomputed."""
        n = self.node_count
        a, b = broken[:, 0], broken[:, 1]
        children = np.unique(np.concatenate([b[self.pred[b] == a], a[self.pred[a] == b]]))
        if children.size == 0:
            return children
        # The forest without the broken tree edges: what no longer hangs from the source is affected.
        tree = np.flatnonzero(self.pred >= 0)
        tree = tree[~np.isin(tree, children)]
        forest = sps.coo_matrix((np.ones(tree.size), (self.pred[tree], tree)), shape=(n + 1, n + 1))
        _, label = connected_components(forest, directed=False)
        affected = np.flatnonzero((label[:n] != label[n]) & np.isfinite(self.key))
        local = np.full(n, -1, np.int64)
        local[affected] = np.arange(affected.size)
        m = affected.size
        S = self.scale
        e0, e1 = edges[intact, 0], edges[intact, 1]
        w = S * lengths[intact]
        inside = (local[e0] >= 0) & (local[e1] >= 0)
        # Entry costs from the untouched nodes around them, the cheapest per affected node.
        into0 = (local[e0] >= 0) & (local[e1] < 0) & np.isfinite(self.key[e1])
        into1 = (local[e1] >= 0) & (local[e0] < 0) & np.isfinite(self.key[e0])
        target = np.concatenate([e0[into0], e1[into1]])
        source = np.concatenate([e1[into0], e0[into1]])
        cost = np.concatenate([self.key[e1[into0]] + w[into0], self.key[e0[into1]] + w[into1]])
        order = np.lexsort((cost, target))
        first = order[np.r_[True, target[order][1:] != target[order][:-1]]] if order.size else order
        rows = np.concatenate([local[e0[inside]], local[e1[inside]], np.full(first.size, m)])
        cols = np.concatenate([local[e1[inside]], local[e0[inside]], local[target[first]]])
        graph = sps.csr_matrix((np.concatenate([w[inside], w[inside], cost[first]]), (rows, cols)), shape=(m + 1, m + 1))
        key, pred = dijkstra(graph, directed=True, indices=m, return_predecessors=True)
        entry = np.full(m, -1, np.int64)
        entry[local[target[first]]] = source[first]
        pred = pred[:m].astype(np.int64)
        self.key[affected] = key[:m]
        self.pred[affected] = np.where(pred == m, entry, np.where(pred >= 0, affected[np.clip(pred, 0, m - 1)], -9999))
        return affected


def _pieces(owner: np.ndarray, e0: np.ndarray, e1: np.ndarray, nodes: np.ndarray, node_count: int):
    """Connected pieces of `nodes` through edges (e0, e1) whose ends share an owner (>= 0).
    Returns (piece label per node of `nodes`, lowest node of each label)."""
    same = (owner[e0] == owner[e1]) & (owner[e0] >= 0)
    local = np.full(node_count, -1, np.int64)
    local[nodes] = np.arange(nodes.size)
    keep = same & (local[e0] >= 0) & (local[e1] >= 0)
    g = sps.coo_matrix((np.ones(int(keep.sum())), (local[e0[keep]], local[e1[keep]])), shape=(nodes.size, nodes.size))
    count, label = connected_components(g, directed=False)
    lowest = np.full(count, np.iinfo(np.int64).max)
    np.minimum.at(lowest, label, nodes)
    return label, lowest


class HandleReassignment:
    """`rebuild_for_damage`, kept up to date as edges break (see the module docstring).

    `update(damaged)` takes the whole damage mask and returns the new `Hierarchy`, or the last
    one when nothing broke (a mask with fewer broken edges, after a reset, starts over).
    `last_recomputed` says how many nodes' distances were recomputed, `last_regrouped` how many
    nodes' pieces were.

    Owners are numbered by the level's sample index (then, for fragments no sample reaches, past
    the samples by their lowest node), so a sample that loses its last edge renumbers nobody.
    """

    def __init__(self, hierarchy: Hierarchy, mesh, fixed_mask: np.ndarray, pattern):
        if hierarchy.clustering != "geodesic":
            raise SolverError(f"incremental reassignment follows geodesic distances; {hierarchy.clustering!r} handles are "
                             "reassigned by hierarchy.rebuild_for_damage")
        self.base = hierarchy
        self.mesh, self.fixed, self.pattern = mesh, np.asarray(fixed_mask, bool), pattern
        self.edges = mesh.edges.astype(np.int64)
        self.lengths = edge_lengths(mesh)
        self._start()

    def _start(self) -> None:
        """The intact mesh's state: every field, piece and the level from scratch."""
        n = self.mesh.node_count
        hierarchy = self.base
        self.intact = np.ones(self.edges.shape[0], bool)
        self.degree = np.bincount(self.edges.ravel(), minlength=n)
        self.fields = [NearestSampleField(level.sample_nodes, self.edges, self.lengths, n) for level in hierarchy.levels]
        self.last_recomputed = self.last_regrouped = 0
        self._build_level1()
        self.hierarchy = self._hierarchy()

    # -- level 1: every fine node -------------------------------------------------------------
    def _free(self) -> np.ndarray:
        return ~self.fixed & (self.degree > 0)

    def _level1_owner(self) -> np.ndarray:
        """Owner per free node: its nearest sample's index, or for a fragment no sample reaches,
        the samples' count plus the fragment's lowest node (`rebuild_for_damage` numbers both
        otherwise; only equality matters to the split)."""
        free = self._free()
        field = self.fields[0]
        owner = np.where(free, field.owner(), -1)
        stray = free & (owner < 0)
        if stray.any():
            e = self.edges[self.intact]
            g = sps.coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(owner.size, owner.size))
            _, frag = connected_components(g, directed=False)
            lowest = np.full(owner.size, np.iinfo(np.int64).max)
            np.minimum.at(lowest, frag, np.arange(owner.size))
            owner[stray] = field.samples.size + lowest[frag[stray]]
        return owner

    def _build_level1(self) -> None:
        """From scratch (at construction): pieces over every node, then the level."""
        n = self.mesh.node_count
        self.owner = self._level1_owner()
        e = self.edges[self.intact]
        label, lowest = _pieces(self.owner, e[:, 0], e[:, 1], np.arange(n), n)
        self.piece = np.where(self.owner >= 0, label, -1)  # piece label per node
        self.piece_lowest = lowest  # per label (labels of unowned nodes included; never used)
        self._number_level1(np.ones(n, bool))

    def _number_level1(self, changed_nodes: np.ndarray) -> None:
        """Handles = pieces numbered by their lowest node; samples and the level's arrays."""
        n = self.mesh.node_count
        used = np.unique(self.piece[self.piece >= 0])
        order = used[np.argsort(self.piece_lowest[used], kind="stable")]
        rank = np.full(self.piece_lowest.size, -1, np.int64)
        rank[order] = np.arange(order.size)
        handle_of = np.where(self.piece >= 0, rank[np.maximum(self.piece, 0)], -1)
        # The sample of a piece: its owner's sample if it holds it, else its lowest node.
        samples = self.piece_lowest[order].copy()
        all_samples = self.fields[0].samples
        kept = np.flatnonzero(self._free()[all_samples])
        s = all_samples[kept][self.owner[all_samples[kept]] == kept]  # (a free sample is its own nearest)
        samples[handle_of[s]] = s
        previous = getattr(self, "level1", None)
        if previous is None or changed_nodes.all():
            level = make_level(order.size, handle_of, samples, self.pattern.rows, self.pattern.columns)
        else:
            level = _merge_gather(previous, handle_of, samples, changed_nodes, self.pattern)
        self.level1 = level

    def update(self, damaged: np.ndarray) -> Hierarchy:
        damaged = np.asarray(damaged, bool)
        if np.any(~damaged & ~self.intact):  # edges healed (a reset): start over from the intact mesh
            self._start()
        broken = np.flatnonzero(damaged & self.intact)
        if broken.size == 0:
            return self.hierarchy
        n = self.mesh.node_count
        old_owner, old_piece = self.owner, self.piece
        self.intact &= ~damaged
        pairs = self.edges[broken]
        np.subtract.at(self.degree, pairs.ravel(), 1)
        recomputed = [f.remove_edges(pairs, self.edges, self.lengths, self.intact) for f in self.fields]
        self.last_recomputed = int(recomputed[0].size) if recomputed else 0
        owner = self._level1_owner()
        # Owners whose pieces may change: those a node joined or left, and those of broken edges' ends.
        moved = np.flatnonzero(owner != old_owner)
        touched = np.unique(np.concatenate([old_owner[moved], owner[moved], old_owner[pairs.ravel()]]))
        touched = touched[touched >= 0]
        redo = np.flatnonzero(np.isin(owner, touched) | np.isin(old_owner, touched))
        self.owner = owner
        piece = old_piece.copy()
        piece[redo] = -1
        e = self.edges[self.intact]
        label, lowest = _pieces(owner, e[:, 0], e[:, 1], redo, n)
        base = self.piece_lowest.size
        piece[redo] = np.where(owner[redo] >= 0, base + label, -1)
        self.piece = piece
        self.piece_lowest = np.concatenate([self.piece_lowest, lowest])
        changed = np.zeros(n, bool)
        changed[redo] = True
        self._number_level1(changed)
        self.last_regrouped = int(redo.size)
        self.hierarchy = self._hierarchy()
        return self.hierarchy

    def _hierarchy(self) -> Hierarchy:
        free = self._free()
        kept = [level.sample_nodes[free[level.sample_nodes]] for level in self.base.levels]

        def nearest(k, samples):
            """Owner per node among `samples`, level k's kept samples: from its repaired field."""
            if not np.array_equal(samples, kept[k]):  # no sample of the level is free: a fallback
                return nearest_sample_exact(length_graph(self.mesh, self.edges[self.intact]), samples)
            field = self.fields[k]
            owner = field.owner()
            return np.where(owner >= 0, (np.cumsum(free[field.samples]) - 1)[np.maximum(owner, 0)], -1)

        levels = [self.level1, *coarser_levels(self.base, self.level1, self.edges[self.intact], free, nearest)]
        return Hierarchy(grid=self.base.grid, levels=levels, homogeneous=self.base.homogeneous, clustering=self.base.clustering)


def _merge_gather(previous: CoarseLevel, handle_of: np.ndarray, samples: np.ndarray, changed_nodes: np.ndarray, pattern) -> CoarseLevel:
    """The level for the new `handle_of`, its gather map updated from `previous`'s: pieces keep
    their order, so blocks of unchanged rows and columns stay sorted; the blocks of changed nodes
    are taken out and merged back in at their sorted places (order: coarse block, then fine block)."""
    count = samples.size
    rows, cols = pattern.rows, pattern.columns
    old = previous.gather_blocks.astype(np.int64)
    keep_old = ~(changed_nodes[rows[old]] | changed_nodes[cols[old]])
    kept = old[keep_old]
    moved = np.flatnonzero(changed_nodes[rows] | changed_nodes[cols])
    hr, hc = handle_of[rows[moved]], handle_of[cols[moved]]
    moved = moved[(hr >= 0) & (hc >= 0)]
    nb = np.int64(rows.shape[0])

    def sort_key(blocks):
        return (handle_of[rows[blocks]].astype(np.int64) * count + handle_of[cols[blocks]]) * nb + blocks

    kk, mk = sort_key(kept), sort_key(moved)
    mo = np.argsort(mk, kind="stable")
    moved, mk = moved[mo], mk[mo]
    at = np.searchsorted(kk, mk)
    blocks = np.insert(kept, at, moved)
    keys = np.insert(kk, at, mk) // nb
    return level_from_gather(count, handle_of, samples, blocks, keys)
