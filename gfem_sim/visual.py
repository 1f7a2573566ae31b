"""The render surface of a fracturing tet mesh: watertight, split along damaged edges, embedded.

The simulator never remeshes: fracture and cutting only mark edges of `TetMesh.edges` as
damaged, and a damaged edge carries no force. The surface drawn for the user must still be a
closed surface per separating piece, and it must follow the deformation. It is built from the
barycentric dual subdivision of the tet mesh:

* Every tet is split into 4 corner cells; the corner cell of local vertex i is bounded by x_i,
  the midpoints m_e of the 3 edges at i, the centroids c_f of the 3 faces at i and the tet
  centroid c_t. A node's corner cells over all its tets form its dual cell; dual cells tile
  the body.
* Two neighbouring dual cells meet in the dual face of their edge: over every tet t around
  edge ij, the quad (m_ij, c_ijk, c_t, c_ijl). A damaged edge turns its dual face into a crack
  face, emitted once for each side, each oriented out of its own node's cell.
* The body's boundary faces are emitted whole where none of their edges is damaged (with the
  midpoints of the edges a split neighbour uses, so there are no T-junctions), and as their 3
  corner quads (x_i, m_ij, c_ijk, m_ik) otherwise.
* Every dual vertex (m_e, c_f or c_t) exists once per *local group*: the nodes of its simplex,
  grouped by the simplex's own intact edges. A face uses, for each of its vertices, the copy of
  the group holding the node that owns the face. This is what lets a crack open: the two sides
  of a crack face share no vertex where the crack separates them, and share vertices exactly
  where it ends (the crack front). The tet centroid is keyed one step finer, by *sheet* of crack
  faces through it (`_tet_sheets`): a tet whose only damaged edges are two opposite ones holds
  two slits of one group that would otherwise pinch together at c_t.

Why the keying closes the surface. Every edge of an emitted polygon lies on one of: a mesh
boundary edge (x_i - m_ij), a segment m_e - c_f inside face f, or a segment c_f - c_t inside
tet t. Around such a segment the body is divided into sectors, one per corner cell incident
to it (2 or 4 around m_e - c_f, 3 around c_f - c_t, the half-space pairs at the boundary), and
two neighbouring sectors are glued exactly when the edge of the tet between their nodes is
intact. The copy of the segment's vertices is keyed by the group of the face or tet that the
segment lies in, and those groups are exactly the glued runs of sectors; so each run, which is
an arc bounded by two emitted faces (the two sides of a crack, or a crack side and a boundary
corner quad), gives the segment's copy exactly two faces, with opposite directions because
both faces bound the same run of cells from outside. The test suite checks this on hundreds of
random damage patterns and all 64 patterns of a tet, also for vertex manifoldness (every
vertex's link is one cycle); no failing configuration is known for meshes whose boundary is a
2-manifold (the generators guarantee that). Crack faces with a single damaged edge in a face
are flat at rest (c_f is that edge's cut point), so such triangles have zero area there.

Geometry. The cut point of a damaged edge is m_e = (1 - t_e) X_a + t_e X_b for the edge's
`cut_parameter` t_e (from its first node a = edges[e, 0]; the midpoint when NaN), c_f is the
mean of the cut points of f's damaged edges (the centroid if there are none) and c_t likewise.
A planar cut thus yields a planar crack surface, and since the dual cells still tile each tet
(the emitted faces are cell boundaries), piece volumes add up to the body's volume.

Embedding. Vertex positions are `embedding @ positions (+ offset)`, one sparse mat-vec per
frame, rebuilt only when the damage changes. A copy whose group is its whole simplex is its
exact barycentric combination of the simplex's nodes. A copy on one side of a crack (a proper
group G) is extrapolated from that side: x = xbar_G + F_a (X_v - Xbar_G), with xbar_G / Xbar_G
the group's node centroid (deformed / rest) and F_a = Ds Dm^-1 the deformation gradient of an
anchor tet that moves with G's side (see `_node_anchors`); F_a is linear in the anchor's node
positions, so the row stays linear and any affine motion of all nodes is reproduced exactly.
Only a side without any anchor (an isolated node, or a fragment too thin to hold a tet whose
nodes are joined by intact edges) falls back to F = I, a pure translation with the group; that
needs the constant `offset` X_v - Xbar_G, which is zero for every other vertex.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import trimesh

from gfem_sim.errors import MeshError
from gfem_sim.mesh.tetmesh import TET_EDGE_PAIRS, TET_FACES, TetMesh

__all__ = ["FACE_EDGE_PAIRS", "SURFACE_FORMATS", "VisualSurface", "build_visual_surface"]

#: (3, 2) int32. Local vertex pairs of a face's edges, for its nodes sorted ascending (a < b < c):
#: ab, ac, bc. Face damage patterns use this bit order.
FACE_EDGE_PAIRS = np.array([[0, 1], [0, 2], [1, 2]], dtype=np.int32)
FACE_EDGE_PAIRS.setflags(write=False)

#: Surface file extensions `export_surface` writes, and the trimesh file type of each.
SURFACE_FORMATS = {".obj": "obj", ".ply": "ply", ".stl": "stl"}


# --------------------------------------------------------------------------------------------
# Constant tables: local groups of every damage pattern, crack-quad orientation
# --------------------------------------------------------------------------------------------


def _group_labels(vertex_count: int, pairs: np.ndarray) -> np.ndarray:
    """(2**P, vertex_count) int64 local group label of each vertex of a simplex, per damage pattern.

    Bit k of the pattern is set when local edge `pairs[k]` is damaged. A vertex's label is the
    smallest local vertex of its connected component over the intact edges, so the label names
    the group and labels of one pattern are comparable. Runs once at import, over constants.
    """
    patterns = 1 << len(pairs)
    labels = np.empty((patterns, vertex_count), dtype=np.int64)
    for pattern in range(patterns):
        label = list(range(vertex_count))
        changed = True
        while changed:  # min-label propagation over the intact edges; a few sweeps at most
            changed = False
            for k, (a, b) in enumerate(pairs):
                low = min(label[a], label[b])
                if not (pattern >> k) & 1 and (label[a] != low or label[b] != low):
                    label[a] = label[b] = low
                    changed = True
        labels[pattern] = label
    return labels


def _even_completions(pairs: np.ndarray) -> np.ndarray:
    """(6, 2) local (r, s) for each tet edge (p, q) with (p, q, r, s) an even permutation.

    For such an ordering the quad (m_pq, c_pqr, c_t, c_pqs) of a positively oriented tet has its
    normal pointing from x_p to x_q, i.e. out of p's corner cell.
    """
    out = np.empty((len(pairs), 2), dtype=np.int64)
    for k, (p, q) in enumerate(pairs):
        r, s = (v for v in range(4) if v not in (p, q))
        order = [p, q, r, s]
        inversions = sum(order[i] > order[j] for i in range(4) for j in range(i + 1, 4))
        out[k] = (r, s) if inversions % 2 == 0 else (s, r)
    return out


def _tet_sheets(tet_group: np.ndarray, quad_faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sheets of crack faces through the centroid of a tet, per damage pattern.

    Near c_t the emitted faces are the sides of the damaged edges' quads; two sides are joined
    when they share the segment c_f - c_t of a face f with the same copy of c_f (same group of f).
    Each sheet (connected set of sides) is a cone around c_t. Keying c_t by group alone would
    pinch two sheets of one group together at c_t (e.g. a spanning tet with two opposite edges
    damaged: two slits meeting at c_t), which keeps every edge shared by two faces but leaves a
    non-manifold vertex; keying it by sheet gives each cone its own copy.
    Returns (sheet (64, 6, 2) int64: sheet of side (local edge, end), -1 where the edge is
    intact; sheet_group (64, S) int64: group label of each sheet, -1 where unused).
    """
    sheet = np.full((64, 6, 2), -1, dtype=np.int64)
    sheet_group = np.full((64, 8), -1, dtype=np.int64)
    for pattern in range(64):
        sides = [(k, end) for k in range(6) if (pattern >> k) & 1 for end in (0, 1)]
        root = {side: side for side in sides}

        def find(side):
            while root[side] != side:
                side = root[side]
            return side

        seen = {}
        for k, end in sides:
            node = TET_EDGE_PAIRS[k, end]
            for face in quad_faces[k]:
                corners = [v for v in range(4) if v != face]
                # node's group within this face (its smallest member), over the face's intact edges
                group = min(v for v in corners if _joined_in_face(pattern, corners, node, v))
                key = (int(face), group)
                if key in seen:
                    root[find((k, end))] = find(seen[key])
                else:
                    seen[key] = (k, end)
        labels = {}
        for side in sides:
            label = labels.setdefault(find(side), len(labels))
            sheet[pattern, side[0], side[1]] = label
            sheet_group[pattern, label] = tet_group[pattern, TET_EDGE_PAIRS[side[0], side[1]]]
    used = int((sheet_group >= 0).sum(axis=1).max())
    return sheet, sheet_group[:, :used]


def _joined_in_face(pattern: int, corners: list[int], a: int, b: int) -> bool:
    """Whether local tet vertices a and b of a face (3 local corners) are joined by the face's
    intact edges under a 6-bit tet damage pattern."""
    if a == b:
        return True
    intact = {
        (int(p), int(q)) for k, (p, q) in enumerate(TET_EDGE_PAIRS)
        if not (pattern >> k) & 1 and p in corners and q in corners
    }
    third = next(v for v in corners if v not in (a, b))
    joined = lambda u, v: (min(u, v), max(u, v)) in intact  # noqa: E731
    return joined(a, b) or (joined(a, third) and joined(third, b))


_TET_GROUP = _group_labels(4, TET_EDGE_PAIRS)  # (64, 4)
_FACE_GROUP = _group_labels(3, FACE_EDGE_PAIRS)  # (8, 3)
# A tet whose intact edges join all four nodes moves as one body with any of them.
_TET_SPANNING = (_TET_GROUP == 0).all(axis=1)  # (64,)
_INTACT_EDGES = 6 - np.array([bin(p).count("1") for p in range(64)])  # (64,)
_RS = _even_completions(TET_EDGE_PAIRS)
# Per local tet edge: (local face holding c_pqr, local face holding c_pqs); face k of TET_FACES
# is the one opposite local vertex k.
_QUAD_FACES = _RS[:, ::-1].copy()
_TET_SHEET, _TET_SHEET_GROUP = _tet_sheets(_TET_GROUP, _QUAD_FACES)
_SHEETS = _TET_SHEET_GROUP.shape[1]  # most sheets through one tet centroid


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------


def _checked_mesh(mesh) -> TetMesh:
    if not isinstance(mesh, TetMesh):
        raise MeshError(f"mesh must be a gfem_sim.mesh.TetMesh, got {type(mesh).__name__}")
    return mesh


def _checked_damage(mesh: TetMesh, damaged) -> np.ndarray:
    """(E,) bool copy of `damaged`; None means no damage. Integer 0/1 arrays (the simulator's
    int32 `State.damage`) are accepted too."""
    edge_count = len(mesh.edges)
    if damaged is None:
        return np.zeros(edge_count, dtype=bool)
    array = np.asarray(damaged)
    if array.shape != (edge_count,):
        raise MeshError(
            f"damaged must have shape ({edge_count},), one flag per row of mesh.edges, got {array.shape}"
        )
    if array.dtype.kind == "b":
        return array.astype(bool, copy=True)
    if array.dtype.kind in "iu":
        bad = (array != 0) & (array != 1)
        if bad.any():
            e = int(np.argmax(bad))
            raise MeshError(f"damaged[{e}] = {array[e]}; an integer damage array must hold only 0 and 1")
        return array.astype(bool)
    raise MeshError(f"damaged must be a bool (or 0/1 integer) array, got dtype {array.dtype}")


def _checked_cut(cut_parameter, damaged: np.ndarray) -> np.ndarray:
    """(E,) float64 cut parameter of every edge: the given one where damaged and not NaN, else 0.5.

    The endpoints 0 and 1 are accepted although they put the cut point on a node: the cutting
    kernel reports them for a cut through a node, and the surface stays closed (only flat).
    """
    edge_count = len(damaged)
    tau = np.full(edge_count, 0.5)
    if cut_parameter is None:
        return tau
    array = np.asarray(cut_parameter)
    if array.shape != (edge_count,):
        raise MeshError(f"cut_parameter must have shape ({edge_count},), got {array.shape}")
    if array.dtype.kind != "f":
        raise MeshError(f"cut_parameter must be a float array (NaN for the midpoint), got dtype {array.dtype}")
    values = array[damaged].astype(np.float64)
    given = ~np.isnan(values)
    bad = given & ~((values >= 0.0) & (values <= 1.0))
    if bad.any():
        k = int(np.argmax(bad))
        e = int(np.flatnonzero(damaged)[k])
        raise MeshError(
            f"cut_parameter[{e}] = {values[k]!r} of a damaged edge must be in [0, 1] or NaN (midpoint)"
        )
    tau[damaged] = np.where(given, values, 0.5)
    return tau


def _checked_positions(positions, node_count: int, name: str = "positions") -> np.ndarray:
    """(n, 3) float64 view or copy of `positions` [m], or MeshError naming what is wrong."""
    array = np.asarray(positions)
    if array.dtype.kind not in "iuf":
        raise MeshError(f"{name} must be a real numeric array, got dtype {array.dtype}")
    if array.shape != (node_count, 3):
        raise MeshError(f"{name} must have shape ({node_count}, 3), got {array.shape}")
    array = np.asarray(array, dtype=np.float64)
    finite = np.isfinite(array).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise MeshError(f"{name}[{i}] is not finite: {array[i].tolist()} ({int((~finite).sum())} rows)")
    return array


# --------------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------------


@dataclass(eq=False)
class VisualSurface:
    """A closed, outward-oriented triangle surface embedded in a tet mesh (`build_visual_surface`).

    triangles: (T, 3) int32 vertex ids, counter-clockwise seen from outside; every edge is
        shared by exactly two triangles, of the same piece.
    embedding: (V, n) float64 CSR: vertex positions = embedding @ node positions (+ offset).
    triangle_piece: (T,) int32 piece id in [0, piece_count) of each triangle.
    piece_count: number of pieces (connected components of the nodes over intact edges).
    offset: (V, 3) float64 [m] constant added to the positions; zero except on the sides of a
        crack that have no anchor tet (they translate with their nodes). None means zero.
    triangle_is_crack: (T,) bool, the triangle lies on a crack face (inside the rest body)
        rather than on the original boundary. None means all False.
    """

    triangles: np.ndarray
    embedding: scipy.sparse.csr_matrix
    triangle_piece: np.ndarray
    piece_count: int
    offset: np.ndarray | None = None
    triangle_is_crack: np.ndarray | None = None
    _translating: bool = field(init=False, repr=False, default=False)

    def __post_init__(self) -> None:
        vertex_count = self.embedding.shape[0]
        if self.offset is None:
            self.offset = np.zeros((vertex_count, 3))
        if self.triangle_is_crack is None:
            self.triangle_is_crack = np.zeros(len(self.triangles), dtype=bool)
        # Skip the add on the (usual) frames where no vertex translates rigidly.
        self._translating = bool(np.any(self.offset))

    def __repr__(self) -> str:
        return (
            f"VisualSurface(vertices={self.vertex_count}, triangles={len(self.triangles)}, "
            f"pieces={self.piece_count}, crack_triangles={int(self.triangle_is_crack.sum())})"
        )

    @property
    def vertex_count(self) -> int:
        """Number of surface vertices V."""
        return self.embedding.shape[0]

    @property
    def node_count(self) -> int:
        """Number of tet-mesh nodes n the embedding reads."""
        return self.embedding.shape[1]

    def vertices(self, positions) -> np.ndarray:
        """(V, 3) float64 surface vertex positions [m] for (n, 3) node positions [m]."""
        positions = _checked_positions(positions, self.node_count)
        out = self.embedding @ positions
        if self._translating:
            out += self.offset
        return out

    def to_trimesh(self, positions) -> trimesh.Trimesh:
        """The whole surface at `positions` as one `trimesh.Trimesh` (process=False)."""
        return trimesh.Trimesh(self.vertices(positions), self.triangles, process=False)

    def pieces(self, positions) -> list[trimesh.Trimesh]:
        """One closed `trimesh.Trimesh` (process=False, own compact vertices) per piece, by id.

        Loops over pieces in Python: meant for export and checks, not for every frame.
        """
        vertices = self.vertices(positions)
        order = np.argsort(self.triangle_piece, kind="stable")
        bounds = np.searchsorted(self.triangle_piece[order], np.arange(self.piece_count + 1))
        out = []
        for piece in range(self.piece_count):
            triangles = self.triangles[order[bounds[piece] : bounds[piece + 1]]]
            used, local = np.unique(triangles, return_inverse=True)
            out.append(trimesh.Trimesh(vertices[used], local.reshape(-1, 3), process=False))
        return out


# --------------------------------------------------------------------------------------------
# Simplices touched by damage, and the key of every dual-vertex copy
# --------------------------------------------------------------------------------------------


class _DualComplex:
    """Tables of one damage pattern and the integer keys naming dual-vertex copies.

    Keys (int64) live in consecutive ranges, one per kind of vertex:
      node x_u:                   u                              in [0, n)
      edge copy m_e of node u:    n + 2 e + (e damaged and u is edges[e, 1])
      face copy c_f of node u:    face_base + 3 f + group label of u in f (f: row of the face table)
      tet copy c_t of a crack side: tet_base + _SHEETS t + sheet of the side in t
      centroid of boundary face b (fans of whole faces with midpoints): fan_base + b
    Only faces of tets with a damaged edge get a face-table row: every face with a damaged edge
    is one, and no other face carries more than one copy.
    """

    def __init__(self, mesh: TetMesh, damaged: np.ndarray, tau: np.ndarray):
        self.mesh, self.damaged, self.tau = mesh, damaged, tau
        n, edges = mesh.node_count, mesh.edges
        self.edge_count = len(edges)
        self.edge_keys = edges[:, 0].astype(np.int64) * n + edges[:, 1]  # ascending: edges are sorted
        bits = 1 << np.arange(6)
        self.tet_pattern = damaged[mesh.tet_edges].astype(np.int64) @ bits  # (m,) 6-bit patterns
        self.affected = np.flatnonzero(self.tet_pattern)
        faces = np.sort(mesh.tets[self.affected][:, TET_FACES], axis=2).reshape(-1, 3)
        face_edges = self.edge_ids(faces[:, FACE_EDGE_PAIRS[:, 0]], faces[:, FACE_EDGE_PAIRS[:, 1]])
        # Edges ab and ac pin down face abc; E^2 fits int64 for any realistic mesh.
        keys = face_edges[:, 0] * self.edge_count + face_edges[:, 1]
        self.face_keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        self.face_nodes = faces[first]  # (Ft, 3) sorted
        self.face_edges = face_edges[first]  # (Ft, 3) ab, ac, bc
        self.face_pattern = damaged[self.face_edges].astype(np.int64) @ bits[:3]
        self.tet_faces = inverse.reshape(-1, 4)  # (ka, 4): face table row of local face k
        self.face_base = n + 2 * self.edge_count
        self.tet_base = self.face_base + 3 * len(self.face_keys)
        self.fan_base = self.tet_base + _SHEETS * mesh.tet_count

    def edge_ids(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Rows of `mesh.edges` joining nodes a and b (any shape, either order), int64."""
        lo, hi = np.minimum(a, b).astype(np.int64), np.maximum(a, b)
        return np.searchsorted(self.edge_keys, lo * self.mesh.node_count + hi)

    def face_ids(self, faces: np.ndarray) -> np.ndarray:
        """(k,) face-table rows of (k, 3) faces (any vertex order); they must be in the table."""
        faces = np.sort(faces, axis=1)
        ab, ac = self.edge_ids(faces[:, 0], faces[:, 1]), self.edge_ids(faces[:, 0], faces[:, 2])
        return np.searchsorted(self.face_keys, ab * self.edge_count + ac)

    def edge_key(self, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        second_side = self.damaged[e] & (u == self.mesh.edges[e, 1])
        return self.mesh.node_count + 2 * e + second_side

    def face_key(self, f: np.ndarray, u: np.ndarray) -> np.ndarray:
        local = (self.face_nodes[f] < u[:, None]).sum(axis=1)  # position of u in the sorted face
        return self.face_base + 3 * f + _FACE_GROUP[self.face_pattern[f], local]

    def tet_key(self, t: np.ndarray, local_edge: np.ndarray, end: int) -> np.ndarray:
        """Copy of c_t used by the side `end` (0: p, 1: q) of local edge (p, q) of tet t."""
        return self.tet_base + _SHEETS * t + _TET_SHEET[self.tet_pattern[t], local_edge, end]


# --------------------------------------------------------------------------------------------
# Faces of the surface, as triangles of copy keys
# --------------------------------------------------------------------------------------------


@dataclass
class _Triangles:
    """Emitted triangles before numbering: (k, 3) int64 copy keys, owning node, crack flag."""

    keys: np.ndarray
    owner: np.ndarray
    crack: np.ndarray

    @staticmethod
    def join(parts: list[_Triangles]) -> _Triangles:
        return _Triangles(
            np.concatenate([p.keys for p in parts]).reshape(-1, 3),
            np.concatenate([p.owner for p in parts]),
            np.concatenate([p.crack for p in parts]),
        )


def _crack_faces(dual: _DualComplex) -> _Triangles:
    """Both sides of the dual quad of every damaged edge in every tet around it.

    Side p of local edge (p, q): (m_pq, c_pqr, c_t, c_pqs), (p, q, r, s) even, which points out of
    p's cell; side q is the reverse. Both sides use the diagonal m - c_t, so their triangles
    never share an edge (the two m copies differ) and the diagonal is private to the quad.
    """
    mesh = dual.mesh
    local_t, local_edge = np.nonzero(dual.damaged[mesh.tet_edges[dual.affected]])
    t = dual.affected[local_t]
    p, q = TET_EDGE_PAIRS[local_edge, 0], TET_EDGE_PAIRS[local_edge, 1]
    face_a = dual.tet_faces[local_t, _QUAD_FACES[local_edge, 0]]  # c_pqr
    face_b = dual.tet_faces[local_t, _QUAD_FACES[local_edge, 1]]  # c_pqs
    e = mesh.tet_edges[t, local_edge].astype(np.int64)
    up, uq = mesh.tets[t, p], mesh.tets[t, q]

    def side(u, end, first, second):
        m, c = dual.edge_key(e, u), dual.tet_key(t, local_edge, end)
        a, b = dual.face_key(first, u), dual.face_key(second, u)
        return [np.stack([m, a, c], axis=1), np.stack([m, c, b], axis=1)]

    keys = np.concatenate(side(up, 0, face_a, face_b) + side(uq, 1, face_b, face_a))
    owner = np.concatenate([up, up, uq, uq])
    return _Triangles(keys, owner, np.ones(len(owner), dtype=bool))


def _boundary_faces(dual: _DualComplex) -> _Triangles:
    """The original boundary: split faces as corner quads, whole faces as triangles or fans.

    A face with a damaged edge is emitted as its 3 corner quads (x_u, m_uv, c_f, m_wu), split
    along the diagonal x_u - c_f. A whole face whose edges no split face uses is its own
    triangle; otherwise it takes the midpoint of each edge a split neighbour uses (else the
    neighbour's x_u - m_uv edges would meet it in a T-junction) and is fanned around its
    centroid, a vertex only it uses.
    """
    mesh = dual.mesh
    faces = mesh.boundary_faces  # (F, 3) counter-clockwise from outside
    edges = dual.edge_ids(faces, np.roll(faces, -1, axis=1))  # (F, 3): edge k joins corners k, k+1
    split = dual.damaged[edges].any(axis=1)
    parts = []

    s = np.flatnonzero(split)
    if s.size:
        f = dual.face_ids(faces[s])
        for corner in range(3):
            u = faces[s, corner]
            x = u.astype(np.int64)
            to_v = dual.edge_key(edges[s, corner], u)
            to_w = dual.edge_key(edges[s, (corner + 2) % 3], u)
            c = dual.face_key(f, u)
            keys = np.concatenate([np.stack([x, to_v, c], axis=1), np.stack([x, c, to_w], axis=1)])
            parts.append(_Triangles(keys, np.concatenate([u, u]), np.zeros(2 * s.size, dtype=bool)))

    used_split = np.zeros(dual.edge_count, dtype=bool)
    used_split[edges[split]] = True
    midpoint = used_split[edges] & ~split[:, None]  # (F, 3)
    plain = np.flatnonzero(~split & ~midpoint.any(axis=1))
    parts.append(_Triangles(faces[plain].astype(np.int64), faces[plain, 0], np.zeros(plain.size, dtype=bool)))

    fanned = np.flatnonzero(midpoint.any(axis=1))
    if fanned.size:
        centre = dual.fan_base + fanned
        for k in range(3):
            u, v = faces[fanned, k].astype(np.int64), faces[fanned, (k + 1) % 3].astype(np.int64)
            m = dual.edge_key(edges[fanned, k], u)  # the edge is intact: one copy
            has = midpoint[fanned, k]
            keys = np.concatenate([
                np.stack([u[has], m[has], centre[has]], axis=1),
                np.stack([m[has], v[has], centre[has]], axis=1),
                np.stack([u[~has], v[~has], centre[~has]], axis=1),
            ])
            owner = np.concatenate([u[has], u[has], u[~has]])
            parts.append(_Triangles(keys, owner, np.zeros(len(owner), dtype=bool)))
    return _Triangles.join(parts)


# --------------------------------------------------------------------------------------------
# Vertices: which simplex, where at rest, which group, and the embedding rows
# --------------------------------------------------------------------------------------------


@dataclass
class _Copies:
    """Dual-vertex copies padded to 4 simplex nodes.

    nodes: (V, 4) node ids (padding repeats a valid id); weights: (V, 4) barycentric weights of
    the rest position over them (0 on padding); valid: (V, 4) real columns; members: (V, 4) the
    columns in the copy's group.
    """

    nodes: np.ndarray
    weights: np.ndarray
    valid: np.ndarray
    members: np.ndarray


def _cut_point_weights(nodes: np.ndarray, pairs: np.ndarray, edge_ids: np.ndarray,
                       dual: _DualComplex) -> np.ndarray:
    """(k, s) weights over a simplex's nodes of the mean cut point of its damaged edges.

    nodes: (k, s) node ids; pairs: (P, 2) local edges; edge_ids: (k, P) their rows of mesh.edges.
    The centroid where no edge is damaged. The cut parameter runs from the lower node id (the
    first node of the sorted edge row).
    """
    k, s = nodes.shape
    damaged = dual.damaged[edge_ids]
    tau = dual.tau[edge_ids]
    first_low = nodes[:, pairs[:, 0]] < nodes[:, pairs[:, 1]]
    on_first = np.where(first_low, 1.0 - tau, tau)  # weight of the cut point on pairs[:, 0]
    weights = np.zeros((k, s))
    for j, (a, b) in enumerate(pairs):  # loop over the P local edges (3 or 6), not over elements
        weights[:, a] += damaged[:, j] * on_first[:, j]
        weights[:, b] += damaged[:, j] * (1.0 - on_first[:, j])
    count = damaged.sum(axis=1, keepdims=True)
    return np.where(count > 0, weights / np.maximum(count, 1), 1.0 / s)


def _padded(nodes: np.ndarray, weights: np.ndarray, members: np.ndarray) -> _Copies:
    k, s = nodes.shape
    pad = 4 - s
    return _Copies(
        np.concatenate([nodes, np.repeat(nodes[:, :1], pad, axis=1)], axis=1).astype(np.int64),
        np.pad(weights, ((0, 0), (0, pad))),
        np.pad(np.ones((k, s), dtype=bool), ((0, 0), (0, pad))),
        np.pad(members, ((0, 0), (0, pad))),
    )


def _decode(keys: np.ndarray, dual: _DualComplex) -> _Copies:
    """The simplex, rest weights and group of each (sorted unique) copy key."""
    mesh = dual.mesh
    n = mesh.node_count
    bounds = np.searchsorted(keys, [n, dual.face_base, dual.tet_base, dual.fan_base])
    node, edge, face, tet, fan = np.split(keys, bounds)
    parts = []

    parts.append(_padded(node[:, None], np.ones((len(node), 1)), np.ones((len(node), 1), dtype=bool)))

    e, label = np.divmod(edge - n, 2)
    nodes = mesh.edges[e].astype(np.int64)
    members = np.where(dual.damaged[e, None], np.stack([label == 0, label == 1], axis=1), True)
    parts.append(_padded(nodes, _cut_point_weights(nodes, np.array([[0, 1]]), e[:, None], dual), members))

    f, label = np.divmod(face - dual.face_base, 3)
    nodes = dual.face_nodes[f].astype(np.int64)
    members = _FACE_GROUP[dual.face_pattern[f]] == label[:, None]
    parts.append(_padded(nodes, _cut_point_weights(nodes, FACE_EDGE_PAIRS, dual.face_edges[f], dual), members))

    t, sheet = np.divmod(tet - dual.tet_base, _SHEETS)
    nodes = mesh.tets[t].astype(np.int64)
    label = _TET_SHEET_GROUP[dual.tet_pattern[t], sheet]
    members = _TET_GROUP[dual.tet_pattern[t]] == label[:, None]
    parts.append(_padded(nodes, _cut_point_weights(nodes, TET_EDGE_PAIRS, mesh.tet_edges[t], dual), members))

    nodes = mesh.boundary_faces[fan - dual.fan_base].astype(np.int64)
    parts.append(_padded(nodes, np.full(nodes.shape, 1.0 / 3.0), np.ones(nodes.shape, dtype=bool)))

    return _Copies(*(np.concatenate([getattr(p, name) for p in parts])
                     for name in ("nodes", "weights", "valid", "members")))


def _best_tet_per_node(tets: np.ndarray, candidates: np.ndarray, score: np.ndarray,
                       wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each wanted node, the candidate tet containing it with the highest score.

    Returns (nodes (k,), tets (k,)) over the wanted nodes that lie in some candidate tet.
    """
    corners = tets[candidates]  # (c, 4)
    keep = wanted[corners].ravel()
    node = corners.ravel()[keep]
    tet = np.repeat(candidates, 4)[keep]
    order = np.lexsort((-score[tet], node))
    node, tet = node[order], tet[order]
    first = np.ones(node.size, dtype=bool)
    first[1:] = node[1:] != node[:-1]
    return node[first], tet[first]


def _node_anchors(dual: _DualComplex, needed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Anchor tet of each needed node: a tet that moves with the node's side of any crack.

    A tet is an anchor for its nodes when its own intact edges join all four of them; among a
    node's anchors the one with the most intact edges wins. A node in no such tet borrows the
    anchor of the nearest node (over intact edges, so in its own piece) that has one: its side
    is then extrapolated with a nearby part of the same fragment.
    Returns (anchor (n,) int64 tet id or -1, quality (n,) int64: intact edges of the node's own
    anchor 1..6, 0 for a borrowed one, -1 for none). Only needed nodes are filled in.
    """
    mesh = dual.mesh
    n = mesh.node_count
    anchor = np.full(n, -1, dtype=np.int64)
    quality = np.full(n, -1, dtype=np.int64)
    wanted = np.zeros(n, dtype=bool)
    wanted[needed] = True
    spanning = _TET_SPANNING[dual.tet_pattern]
    score = _INTACT_EDGES[dual.tet_pattern]
    candidates = np.flatnonzero(spanning & wanted[mesh.tets].any(axis=1))
    node, tet = _best_tet_per_node(mesh.tets, candidates, score, wanted)
    anchor[node], quality[node] = tet, score[tet]

    missing = needed[anchor[needed] < 0]
    if missing.size == 0:
        return anchor, quality
    # Rare: grow anchors out from every node that has one, one intact-edge hop per sweep.
    everyone = np.ones(n, dtype=bool)
    node, tet = _best_tet_per_node(mesh.tets, np.flatnonzero(spanning), score, everyone)
    borrowed = np.full(n, -1, dtype=np.int64)
    borrowed[node] = tet
    a, b = mesh.edges[~dual.damaged].T
    while (borrowed[missing] < 0).any():
        has = borrowed >= 0
        forward, backward = has[a] & ~has[b], has[b] & ~has[a]
        if not (forward.any() or backward.any()):
            break  # the rest lie in pieces without any anchor tet
        borrowed[b[forward]] = borrowed[a[forward]]
        borrowed[a[backward]] = borrowed[b[backward]]
    anchor[missing] = borrowed[missing]
    quality[missing] = np.where(borrowed[missing] >= 0, 0, -1)
    return anchor, quality


def _embedding(copies: _Copies, dual: _DualComplex) -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """(V, n) CSR embedding and (V, 3) offset [m] of the copies.

    Whole-group copies: their barycentric weights. Proper groups G: x = xbar_G + F_a (X_v - Xbar_G)
    with F_a = Ds Dm^-1 of the anchor tet a; writing beta = Dm^-1 (X_v - Xbar_G), F_a (X_v - Xbar_G)
    = sum_k beta_k x_{a_k} - (sum_k beta_k) x_{a_0}, linear in the anchor's nodes, and the row's
    weights sum to 1, so translations and all affine maps are reproduced. No anchor: F = I, and
    the constant X_v - Xbar_G goes into the offset.
    """
    mesh = dual.mesh
    X = mesh.vertices
    vertex_count = len(copies.nodes)
    whole = (copies.members | ~copies.valid).all(axis=1)
    rows, cols, vals = [], [], []

    w = np.flatnonzero(whole)
    nonzero = copies.valid[w] & (copies.weights[w] != 0.0)
    rows.append(np.repeat(w, 4).reshape(-1, 4)[nonzero])
    cols.append(copies.nodes[w][nonzero])
    vals.append(copies.weights[w][nonzero])

    offset = np.zeros((vertex_count, 3))
    g = np.flatnonzero(~whole)
    if g.size:
        nodes, members = copies.nodes[g], copies.members[g]
        size = members.sum(axis=1, keepdims=True)
        rest = np.einsum("kj,kjd->kd", copies.weights[g], X[nodes])
        group_rest = np.einsum("kj,kjd->kd", members / size, X[nodes])
        arm = rest - group_rest  # X_v - Xbar_G, a constant of the rest geometry

        rows.append(np.repeat(g, 4).reshape(-1, 4)[members])
        cols.append(nodes[members])
        vals.append(np.broadcast_to(1.0 / size, members.shape)[members])

        anchor, quality = _node_anchors(dual, np.unique(nodes[members]))
        column = np.where(members, quality[nodes], -2).argmax(axis=1)
        chosen = anchor[nodes[np.arange(g.size), column]]
        held = chosen >= 0
        corners = mesh.tets[chosen[held]]  # (h, 4)
        rest_shape = np.transpose(X[corners[:, 1:]] - X[corners[:, :1]], (0, 2, 1))  # Dm, columns
        beta = np.linalg.solve(rest_shape, arm[held][:, :, None])[:, :, 0]  # (h, 3)
        rows.append(np.repeat(g[held], 4))
        cols.append(corners.ravel())
        vals.append(np.concatenate([-beta.sum(axis=1, keepdims=True), beta], axis=1).ravel())
        offset[g[~held]] = arm[~held]

    embedding = scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(vertex_count, mesh.node_count),
    ).tocsr()  # sums the duplicates where an anchor node is also a group node
    embedding.eliminate_zeros()
    return embedding, offset


# --------------------------------------------------------------------------------------------
# Pieces and the builder
# --------------------------------------------------------------------------------------------


def _node_pieces(mesh: TetMesh, damaged: np.ndarray) -> np.ndarray:
    """(n,) int32 connected component of every node over the intact edges."""
    a, b = mesh.edges[~damaged].T
    graph = scipy.sparse.coo_matrix(
        (np.ones(a.size, dtype=np.int8), (a, b)), shape=(mesh.node_count, mesh.node_count)
    )
    return scipy.sparse.csgraph.connected_components(graph, directed=False)[1].astype(np.int32)


def build_visual_surface(mesh: TetMesh, damaged=None, cut_parameter=None) -> VisualSurface:
    """The watertight render surface of `mesh` split along its damaged edges.

    mesh: the rest `TetMesh` (boundary a closed 2-manifold, as the generators make it).
    damaged: (E,) bool over `mesh.edges` (0/1 integers accepted; None = no damage).
    cut_parameter: (E,) float, read only where damaged: where the damage surface crossed the edge,
        as a fraction from edges[e, 0], in [0, 1]; NaN for the midpoint. None = all midpoints.
    Returns a `VisualSurface`; evaluate it each frame with `.vertices(positions)`. Rebuild it
    only when the damage changes. Cost grows with the boundary size and the number of damaged
    edges; the rest of the mesh is only touched by O(m) vectorised passes.
    """
    mesh = _checked_mesh(mesh)
    damaged = _checked_damage(mesh, damaged)
    tau = _checked_cut(cut_parameter, damaged)
    dual = _DualComplex(mesh, damaged, tau)
    emitted = _Triangles.join([_boundary_faces(dual), _crack_faces(dual)])
    keys, triangles = np.unique(emitted.keys, return_inverse=True)
    embedding, offset = _embedding(_decode(keys, dual), dual)

    node_piece = _node_pieces(mesh, damaged)
    # Number only pieces that own triangles (all of them, unless some node is in no tet).
    pieces, triangle_piece = np.unique(node_piece[emitted.owner], return_inverse=True)
    return VisualSurface(
        triangles=triangles.reshape(-1, 3).astype(np.int32),
        embedding=embedding,
        triangle_piece=triangle_piece.astype(np.int32),
        piece_count=len(pieces),
        offset=offset,
        triangle_is_crack=emitted.crack,
    )
