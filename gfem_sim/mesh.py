"""Tetrahedral meshes: the `TetMesh` container, validation, lattice generators and file I/O.

All coordinates are in metres. A `TetMesh` is immutable: its arrays are read-only once it
comes out of `validate` (which every generator and loader goes through), so the derived
tables (edges, boundary faces, adjacency, ...) are computed once, on first use, and stay valid.

Generated meshes are cubic lattices whose cubes are each split into 6 tetrahedra by the
Kuhn (Freudenthal) subdivision along the main diagonal. Because every cube is split the same
way, neighbouring cubes share faces conformally. Curved shapes (`sphere`, `from_surface`) keep
the cubes whose centre lies inside the shape (plus the few that keep the boundary a manifold),
then move the boundary nodes onto the true surface. Tets that the move would flatten are peeled
off where harmless, and a node is held back part of the way where the full move would still
invert or flatten a tet.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from itertools import permutations
from pathlib import Path

import meshio
import numpy as np
import scipy.sparse
import trimesh

from .errors import MeshError

__all__ = [
    "TET_EDGE_PAIRS",
    "TET_FACES",
    "SURFACE_EXTENSIONS",
    "TetMesh",
    "validate",
    "check_conforming",
    "box",
    "graded_axis",
    "tensor_box",
    "fork",
    "fork_cells",
    "beam",
    "sphere",
    "cells_for_tet_count",
    "load",
    "from_surface",
    "remove_unused_vertices",
]

log = logging.getLogger("gfem.mesh")


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


#: (6, 2) int32. Local vertex pairs of a tet's edges, in the fixed order used by `TetMesh.tet_edges`.
TET_EDGE_PAIRS = _frozen(np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int32))

#: (4, 3) int32. Local vertex triples of a tet's faces; face i is opposite vertex i and is
#: counter-clockwise seen from outside a positively oriented tet (its normal points out).
TET_FACES = _frozen(np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int32))

#: File extensions that `load` hands to `from_surface` (closed triangle surfaces).
SURFACE_EXTENSIONS = frozenset({".obj", ".stl", ".ply", ".off", ".glb", ".gltf"})

# A lattice tet has shape quality 0.66 (see `_shape_quality`); a boundary move may lower it to this.
_MIN_QUALITY = 0.1
# Boundary nodes that would spoil a tet retreat towards their lattice position in this many steps.
_RETREAT_STEPS = 4
_INT32_MAX = np.iinfo(np.int32).max


# --------------------------------------------------------------------------------------------
# Array kernels shared by the container and the generators
# --------------------------------------------------------------------------------------------


def _signed_volumes(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m,) float64 signed volumes [m^3] = det([x1-x0, x2-x0, x3-x0]) / 6."""
    x = vertices[tets]
    d = x[:, 1:] - x[:, :1]
    return np.einsum("ij,ij->i", d[:, 0], np.cross(d[:, 1], d[:, 2])) / 6.0


def _edge_lengths(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m, 6) float64 lengths [m] of each tet's edges in `TET_EDGE_PAIRS` order."""
    x = vertices[tets]
    return np.linalg.norm(x[:, TET_EDGE_PAIRS[:, 1]] - x[:, TET_EDGE_PAIRS[:, 0]], axis=2)


def _shape_quality(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m,) float64 scale-free shape quality 6*sqrt(2)*V / L_rms^3.

    1 for a regular tet, 0.66 for a Kuhn lattice tet, 0 when flat, negative when inverted.
    """
    rms = np.sqrt(np.mean(_edge_lengths(vertices, tets) ** 2, axis=1))
    return 6.0 * np.sqrt(2.0) * _signed_volumes(vertices, tets) / rms**3


def _unique_rows(rows: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique rows of a (k, d) array of ints in [0, n), in lexicographic order.

    Returns (unique (u, d), inverse (k,) int64, counts (u,) int64). Packing each row into one
    int64 key makes this a 1-D sort, several times faster than np.unique(axis=0).
    """
    d = rows.shape[1]
    if float(n) ** d >= 2.0**63:
        unique, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        return unique, inverse.ravel(), counts
    keys = np.zeros(len(rows), dtype=np.int64)
    for column in range(d):
        keys = keys * n + rows[:, column]
    unique_keys, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    unique = np.empty((len(unique_keys), d), dtype=rows.dtype)
    for column in reversed(range(d)):
        unique[:, column] = unique_keys % n
        unique_keys = unique_keys // n
    return unique, inverse, counts


def _boundary_faces(tets: np.ndarray, n: int) -> np.ndarray:
    """(F, 3) int32 outward-oriented faces that belong to exactly one tet."""
    faces = tets[:, TET_FACES].reshape(-1, 3)
    _, inverse, counts = _unique_rows(np.sort(faces, axis=1), n)
    return np.ascontiguousarray(faces[counts[inverse] == 1], dtype=np.int32)


def _boundary_nodes(tets: np.ndarray, n: int) -> np.ndarray:
    """(k,) int32 sorted unique ids of the vertices on boundary faces."""
    return np.unique(_boundary_faces(tets, n)).astype(np.int32)


def _compact(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`remove_unused_vertices` plus the (n,) old -> new index map (-1 for dropped vertices)."""
    used = np.zeros(len(vertices), dtype=bool)
    used[tets] = True
    new_index = np.where(used, np.cumsum(used) - 1, -1)
    return vertices[used], new_index[tets].astype(tets.dtype), new_index


def remove_unused_vertices(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices that no tet references and renumber the tets to match.

    vertices: (n, 3) float [m]; tets: (m, 4) int in [0, n).
    Returns (vertices (n', 3) same dtype, tets (m, 4) same dtype), keeping the vertex order.
    """
    vertices, tets, _ = _compact(np.asarray(vertices), np.asarray(tets))
    return vertices, tets


# --------------------------------------------------------------------------------------------
# The container
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TetMesh:
    """A linear tetrahedral mesh at rest.

    vertices: (n, 3) float64 rest positions [m], C-contiguous.
    tets: (m, 4) int32 vertex indices, positively oriented (signed volume > 0).

    Build it with `validate` (or a generator / `load`, which call it): that checks the
    invariants above and makes both arrays read-only. Direct construction only coerces dtypes
    and checks shapes. Derived tables are cached on first access.
    """

    vertices: np.ndarray
    tets: np.ndarray

    def __post_init__(self) -> None:
        vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        tets = np.ascontiguousarray(self.tets, dtype=np.int32)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise MeshError(f"vertices must have shape (n, 3), got {vertices.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise MeshError(f"tets must have shape (m, 4), got {tets.shape}")
        # Frozen dataclass: the coerced arrays replace the given ones through object.__setattr__.
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "tets", tets)

    def __repr__(self) -> str:
        return f"TetMesh(nodes={self.node_count}, tets={self.tet_count})"

    @property
    def node_count(self) -> int:
        """Number of vertices n."""
        return len(self.vertices)

    @property
    def tet_count(self) -> int:
        """Number of tetrahedra m."""
        return len(self.tets)

    @cached_property
    def volumes(self) -> np.ndarray:
        """(m,) float64 signed volumes [m^3] = det([x1-x0, x2-x0, x3-x0]) / 6."""
        return _frozen(_signed_volumes(self.vertices, self.tets))

    @cached_property
    def _edge_table(self) -> tuple[np.ndarray, np.ndarray]:
        pairs = np.sort(self.tets[:, TET_EDGE_PAIRS], axis=2).reshape(-1, 2)
        edges, inverse, _ = _unique_rows(pairs, self.node_count)
        return (
            _frozen(edges.astype(np.int32)),
            _frozen(inverse.reshape(-1, 6).astype(np.int32)),
        )

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int32 unique undirected edges, each row sorted (a < b), rows in lexicographic order."""
        return self._edge_table[0]

    @property
    def tet_edges(self) -> np.ndarray:
        """(m, 6) int32 row of `edges` for each tet edge, local order `TET_EDGE_PAIRS`."""
        return self._edge_table[1]

    @cached_property
    def boundary_faces(self) -> np.ndarray:
        """(F, 3) int32 faces belonging to exactly one tet, counter-clockwise seen from outside."""
        return _frozen(_boundary_faces(self.tets, self.node_count))

    @cached_property
    def boundary_nodes(self) -> np.ndarray:
        """(k,) int32 sorted unique ids of the vertices on the boundary surface."""
        return _frozen(np.unique(self.boundary_faces).astype(np.int32))

    @cached_property
    def node_adjacency(self) -> scipy.sparse.csr_matrix:
        """(n, n) symmetric CSR matrix; entry (a, b) = rest length [m] of edge a-b, else absent."""
        a, b = self.edges[:, 0], self.edges[:, 1]
        lengths = np.linalg.norm(self.vertices[b] - self.vertices[a], axis=1)
        return scipy.sparse.csr_matrix(
            (np.concatenate([lengths, lengths]), (np.concatenate([a, b]), np.concatenate([b, a]))),
            shape=(self.node_count, self.node_count),
        )

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 [min corner, max corner] of the rest positions [m]."""
        return _frozen(np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)]))

    def to_meshio(self) -> meshio.Mesh:
        """The mesh as a `meshio.Mesh` with one "tetra" cell block."""
        return meshio.Mesh(self.vertices, [("tetra", self.tets)])

    def save(self, path: str | Path, file_format: str | None = None) -> None:
        """Write the mesh with meshio; the format follows the extension unless given."""
        meshio.write(path, self.to_meshio(), file_format=file_format)

    def surface_trimesh(self) -> trimesh.Trimesh:
        """The boundary surface as a `trimesh.Trimesh` (process=False), outward normals.

        Its vertices are only the boundary nodes, in `boundary_nodes` order, so surface vertex i
        is tet-mesh vertex `boundary_nodes[i]`.
        """
        nodes = self.boundary_nodes
        faces = np.searchsorted(nodes, self.boundary_faces)
        return trimesh.Trimesh(vertices=self.vertices[nodes], faces=faces, process=False)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _checked_vertices(vertices) -> np.ndarray:
    """(n, 3) float64 copy of `vertices`, or MeshError naming what is wrong."""
    try:
        vertices = np.asarray(vertices)
    except ValueError as exc:  # ragged nested lists
        raise MeshError(f"vertices is not a rectangular array: {exc}") from None
    if vertices.dtype.kind not in "iuf":
        raise MeshError(f"vertices must be a real numeric array, got dtype {vertices.dtype}")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"vertices must have shape (n, 3), got {vertices.shape}")
    if len(vertices) == 0:
        raise MeshError("vertices is empty")
    vertices = np.array(vertices, dtype=np.float64, order="C")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise MeshError(
            f"vertices[{i}] is not finite: {vertices[i].tolist()} "
            f"({int(bad.sum())} non-finite vertices in total)"
        )
    return vertices


def _checked_tets(tets, n: int) -> np.ndarray:
    """(m, 4) int32 copy of `tets` with indices in [0, n) and 4 distinct vertices per tet."""
    try:
        tets = np.asarray(tets)
    except ValueError as exc:
        raise MeshError(f"tets is not a rectangular array: {exc}") from None
    if tets.dtype.kind not in "iu":
        raise MeshError(f"tets must be an integer array, got dtype {tets.dtype}")
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise MeshError(f"tets must have shape (m, 4), got {tets.shape}")
    if len(tets) == 0:
        raise MeshError("tets is empty")
    if n > _INT32_MAX:
        raise MeshError(f"vertices has {n} rows; int32 tet indices allow at most {_INT32_MAX}")
    out_of_range = ((tets < 0) | (tets >= n)).any(axis=1)
    if out_of_range.any():
        i = int(np.argmax(out_of_range))
        raise MeshError(
            f"tets[{i}] = {tets[i].tolist()} has a vertex index outside [0, {n}) "
            f"({int(out_of_range.sum())} such tets in total)"
        )
    tets = np.array(tets, dtype=np.int32, order="C")
    ordered = np.sort(tets, axis=1)
    repeated = (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)
    if repeated.any():
        i = int(np.argmax(repeated))
        raise MeshError(f"tets[{i}] = {tets[i].tolist()} uses the same vertex twice")
    return tets


def _raise_if_degenerate(
    vertices: np.ndarray, tets: np.ndarray, volumes: np.ndarray, volume_tol: float
) -> None:
    # Relative to the tet's own size, so the test means the same at millimetre and metre scale.
    mean_edge = _edge_lengths(vertices, tets).mean(axis=1)
    degenerate = np.abs(volumes) <= volume_tol * mean_edge**3
    if degenerate.any():
        i = int(np.argmax(degenerate))
        count = int(degenerate.sum())
        raise MeshError(
            f"tets[{i}] is degenerate: volume {volumes[i]:.3g} m^3 "
            f"(vertices {', '.join(str(v) for v in tets[i])})"
            + (f"; {count} degenerate tets in total" if count > 1 else "")
        )


def validate(vertices, tets, *, volume_tol: float = 1e-12) -> TetMesh:
    """Check a tet mesh and return it as an immutable `TetMesh` (fresh copies).

    vertices: (n, 3) real array of rest positions [m] -> float64, C-contiguous, read-only.
    tets: (m, 4) integer array of vertex indices -> int32, C-contiguous, read-only.
    volume_tol: a tet is degenerate when |signed volume| <= volume_tol * (mean edge length)^3.

    Raises MeshError for wrong shapes or dtypes, non-finite coordinates, out-of-range indices,
    a vertex repeated within a tet, or a degenerate tet; the message names the array or element.
    Inverted tets (negative volume) are reoriented by swapping their last two vertices, with a
    warning on the "gfem.mesh" logger.
    """
    vertices = _checked_vertices(vertices)
    tets = _checked_tets(tets, len(vertices))
    volumes = _signed_volumes(vertices, tets)
    _raise_if_degenerate(vertices, tets, volumes, volume_tol)
    inverted = volumes < 0
    if inverted.any():
        log.warning(
            "reoriented %d inverted tets (of %d) by swapping two vertices", inverted.sum(), len(tets)
        )
        tets[inverted] = tets[inverted][:, [0, 1, 3, 2]]
    return TetMesh(_frozen(vertices), _frozen(tets))


def check_conforming(mesh: TetMesh) -> None:
    """MeshError unless `mesh` is conforming: no triangle face is shared by more than two tets,
    and two tets sharing a face lie on opposite sides of it.

    Run on meshes read from files: a tet that was inverted because its vertex was dragged across
    a neighbour (a folded mesh) passes `validate` once reoriented, but then overlaps that
    neighbour; this finds it. (A tet merely listed in the other vertex order does not overlap.)
    """
    tets = mesh.tets
    faces = tets[:, TET_FACES].reshape(-1, 3)  # outward for a positive tet
    order = np.argsort(faces, axis=1, kind="stable")
    # Parity of the permutation sorting each face: two tets on opposite sides of a shared face
    # list it with opposite orientation, i.e. opposite parity.
    parity = ((order[:, 0] > order[:, 1]).astype(np.int8) + (order[:, 0] > order[:, 2])
              + (order[:, 1] > order[:, 2])) % 2
    _, inverse, counts = _unique_rows(np.sort(faces, axis=1), mesh.node_count)
    owner = np.arange(len(faces)) // 4
    crowded = counts[inverse] > 2
    if crowded.any():
        face = int(inverse[np.argmax(crowded)])
        sharing = owner[inverse == face]
        raise MeshError(
            f"face (vertices {', '.join(str(v) for v in np.sort(faces[np.argmax(crowded)]))}) is shared by "
            f"{len(sharing)} tets ({', '.join(f'tets[{t}]' for t in sharing[:6])}); a face borders at most 2"
        )
    paired = np.flatnonzero(counts[inverse] == 2)
    paired = paired[np.argsort(inverse[paired], kind="stable")]  # the two sides of each face adjacent
    first, second = paired[0::2], paired[1::2]
    same_side = parity[first] == parity[second]
    if same_side.any():
        k = int(np.argmax(same_side))
        a_tet, b_tet = int(owner[first[k]]), int(owner[second[k]])
        raise MeshError(
            f"tets[{a_tet}] and tets[{b_tet}] overlap: both lie on the same side of their shared face "
            f"(vertices {', '.join(str(v) for v in np.sort(faces[first[k]]))}); the mesh is folded (an inverted "
            f"element) or holds a duplicate tet ({int(same_side.sum())} such faces in total)"
        )


# --------------------------------------------------------------------------------------------
# Lattice generators
# --------------------------------------------------------------------------------------------


def _kuhn_corners() -> np.ndarray:
    """(6, 4, 3) int corner offsets (0/1 per axis) of the 6 Kuhn tets of the unit cube.

    Tet for axis permutation p walks 000 -> e_p0 -> e_p0+e_p1 -> 111, so all six share the main
    diagonal; the walk's volume sign is the parity of p, so odd ones get two vertices swapped.
    """
    eye = np.eye(3, dtype=int)
    tets = []
    for p in permutations(range(3)):
        walk = np.cumsum([np.zeros(3, dtype=int), eye[p[0]], eye[p[1]], eye[p[2]]], axis=0)
        if np.linalg.det(eye[list(p)]) < 0:
            walk = walk[[0, 1, 3, 2]]
        tets.append(walk)
    return np.array(tets)


_KUHN_CORNERS = _frozen(_kuhn_corners())


def _lattice_points(origin: np.ndarray, size: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """((cx+1)(cy+1)(cz+1), 3) float64 lattice nodes [m], x-major; the far corner is exact."""
    axes = [origin[i] + size[i] * (np.arange(cells[i] + 1) / cells[i]) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _kuhn_tets(cells: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """(6 * kept cubes, 4) int32 Kuhn tets of the kept cubes of a (cx, cy, cz) lattice.

    keep: optional (cx, cy, cz) bool mask of cubes to split; all cubes when None.
    """
    cx, cy, cz = (int(c) for c in cells)
    strides = np.array([(cy + 1) * (cz + 1), cz + 1, 1])
    i, j, k = np.meshgrid(np.arange(cx), np.arange(cy), np.arange(cz), indexing="ij")
    cube_origin = i * strides[0] + j * strides[1] + k
    cube_origin = cube_origin[keep] if keep is not None else cube_origin.ravel()
    offsets = _KUHN_CORNERS @ strides  # (6, 4)
    return (cube_origin[:, None, None] + offsets[None]).reshape(-1, 4).astype(np.int32)


def _window_corner(array: np.ndarray, corner: tuple) -> np.ndarray:
    """View of one corner of every 2-wide window of `array`.

    corner: per axis 0 or 1 (which end of the window along that axis) or None (axis not windowed).
    """
    return array[
        tuple(
            slice(None) if c is None else slice(c, array.shape[axis] - 1 + c)
            for axis, c in enumerate(corner)
        )
    ]


def _pinch_windows(keep: np.ndarray) -> list[tuple[np.ndarray, list[tuple]]]:
    """Windows where the cube set `keep` has a non-manifold boundary, as (mask, window corners).

    These are the critical configurations of digital topology: a 2x2 window in an axis plane
    whose two kept cubes are diagonal (they touch only along an edge; equally, the two holes do),
    and a 2x2x2 window with exactly two antipodal cubes kept, or exactly two antipodal holes.
    """
    found = []
    for plane in ((0, 1), (0, 2), (1, 2)):
        corners = []
        for da, db in ((0, 0), (1, 0), (0, 1), (1, 1)):
            corner = [None, None, None]
            corner[plane[0]], corner[plane[1]] = da, db
            corners.append(tuple(corner))
        c00, c10, c01, c11 = (_window_corner(keep, c) for c in corners)
        found.append(((c00 & c11 & ~c10 & ~c01) | (c10 & c01 & ~c00 & ~c11), corners))
    corners = list(np.ndindex(2, 2, 2))
    cube = {c: _window_corner(keep, c) for c in corners}
    kept = sum(v.astype(np.int8) for v in cube.values())
    antipodal = np.zeros(kept.shape, dtype=bool)
    for c in corners[:4]:
        opposite = tuple(1 - i for i in c)
        antipodal |= (kept == 2) & cube[c] & cube[opposite]
        antipodal |= (kept == 6) & ~cube[c] & ~cube[opposite]
    found.append((antipodal, corners))
    return found


def _fill_pinches(keep: np.ndarray) -> np.ndarray:
    """Add cubes to a (cx, cy, cz) bool mask until the boundary of the kept cubes is a 2-manifold.

    On a non-manifold boundary (cubes meeting only along an edge or at a corner) boundary nodes
    cannot be moved safely, and the surface is not a closed 2-manifold. Every cube of a pinching
    window is filled; filling only grows the mask, so the loop ends.
    """
    # An outer layer of holes: no pattern can ask to fill it (each needs a kept cube on every side).
    keep = np.pad(keep, 1)
    while True:
        fill = np.zeros_like(keep)
        for pinch, corners in _pinch_windows(keep):
            for corner in corners:
                _window_corner(fill, corner)[...] |= pinch
        fill &= ~keep
        if not fill.any():
            return keep[1:-1, 1:-1, 1:-1]
        keep |= fill


def _voxel_mesh(origin: np.ndarray, spacing: float, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kuhn-split the kept cubes of a lattice of cubes of edge `spacing` [m] from `origin`.

    keep: (cx, cy, cz) bool. Returns (vertices (n, 3) float64 [m], tets (m, 4) int32), unused
    lattice nodes removed.
    """
    keep = _fill_pinches(keep)
    cells = np.array(keep.shape)
    vertices = _lattice_points(origin, spacing * cells, cells)
    return remove_unused_vertices(vertices, _kuhn_tets(cells, keep))


def _cube_centres(origin: np.ndarray, spacing: float, cells: np.ndarray) -> np.ndarray:
    """(cx*cy*cz, 3) float64 centres [m] of the lattice cubes, in the order of a (cx, cy, cz) mask."""
    axes = [origin[i] + spacing * (np.arange(cells[i]) + 0.5) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _volume_gradients(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m, 4, 3) float64 d(signed volume)/d(vertex position) [m^2] of each tet vertex.

    Moving a vertex towards its opposite face shrinks the tet at the rate of a third of that
    face's area, hence minus the face's outward area vector / 3.
    """
    face = vertices[tets[:, TET_FACES]]  # (m, 4, 3 corners, 3)
    return -np.cross(face[:, :, 1] - face[:, :, 0], face[:, :, 2] - face[:, :, 0]) / 6.0


def _move_boundary(vertices: np.ndarray, tets: np.ndarray, nodes: np.ndarray, targets: np.ndarray,
                   min_quality: float = _MIN_QUALITY) -> tuple[np.ndarray, np.ndarray]:
    """Move `nodes` towards `targets` as far as every tet stays at shape quality >= min_quality.

    vertices: (n, 3) float64 [m]; tets: (m, 4); nodes: (k,) ids; targets: (k, 3) [m].
    In each spoiled tet, the node whose move shrinks it most retreats a step (1/`_RETREAT_STEPS`
    of its move) towards its start; this repeats until no tet is spoiled. A tet whose moving
    nodes are all back at the start is the original lattice tet, so the loop always ends.
    Returns (moved vertices (n, 3), fraction of the move made per node (k,) in [0, 1]).
    """
    slot = np.full(len(vertices), -1)
    slot[nodes] = np.arange(len(nodes))
    near = tets[(slot[tets] >= 0).any(axis=1)]  # only tets touching a moving node can change
    start = vertices[nodes]
    move = targets - start
    fraction = np.ones(len(nodes))
    moved = vertices.copy()
    while True:
        moved[nodes] = start + fraction[:, None] * move
        spoiled = near[_shape_quality(moved, near) < min_quality]
        spoiled_slots = slot[spoiled]
        movable = (spoiled_slots >= 0) & (fraction[spoiled_slots] > 0)
        rate = np.einsum("tij,tij->ti", _volume_gradients(moved, spoiled), move[spoiled_slots])
        rate = np.where(movable, rate, np.inf)
        worst = np.argmin(rate, axis=1)
        has_mover = movable.any(axis=1)
        retreat = np.unique(spoiled_slots[has_mover, worst[has_mover]])
        if retreat.size == 0:
            return moved, fraction
        fraction[retreat] = np.maximum(fraction[retreat] - 1.0 / _RETREAT_STEPS, 0.0)


def _vertex_disjoint(
    candidates: np.ndarray, tets: np.ndarray, n: int, priority: np.ndarray
) -> np.ndarray:
    """The candidate tets (ids) that share no vertex with a candidate of lower priority value.

    priority: (m,) distinct values. Random priorities (rather than tet order, which follows the
    lattice and so lets only one tet of each row win) keep the number of rounds small.
    """
    owner = np.full(n, np.inf)
    np.minimum.at(owner, tets[candidates].ravel(), np.repeat(priority[candidates], 4))
    return candidates[(owner[tets[candidates]] == priority[candidates, None]).all(axis=1)]


def _removable_caps(tets: np.ndarray, alive: np.ndarray, exposed: np.ndarray,
                    boundary_faces: np.ndarray, n: int) -> np.ndarray:
    """(m,) bool: live tets whose removal leaves the boundary a closed 2-manifold.

    exposed: (m, 4) bool, face i (opposite vertex i) is on the boundary; boundary_faces: (F, 3).
    With two exposed faces, removal swaps them for the two hidden ones (an edge flip of the
    surface); that is only manifold if the hidden faces' common edge (between the two vertices
    opposite the exposed faces) is not already a surface edge. With three exposed faces the apex
    (opposite the hidden face) must belong to no other tet. A lone tet (four) can always go.
    """
    ok = np.zeros(len(tets), dtype=bool)
    count = exposed.sum(axis=1)
    two = np.flatnonzero(alive & (count == 2))
    if two.size:
        hinge = np.sort(tets[two][exposed[two]].reshape(-1, 2), axis=1)
        surface_edges = np.sort(boundary_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        ok[two] = ~np.isin(hinge[:, 0].astype(np.int64) * n + hinge[:, 1],
                           surface_edges[:, 0].astype(np.int64) * n + surface_edges[:, 1])
    three = np.flatnonzero(alive & (count == 3))
    if three.size:
        usage = np.bincount(tets[alive].ravel(), minlength=n)
        apex = tets[three][~exposed[three]]
        ok[three] = usage[apex] == 1
    ok[alive & (count == 4)] = True
    return ok


def _peel_slivers(tets: np.ndarray, n: int, spoiled: np.ndarray) -> np.ndarray:
    """(m,) bool mask of the tets to keep: those that moving the boundary onto a smooth surface
    would flatten are removed, where that is harmless.

    A tet with all four vertices on the boundary becomes a sliver once they all lie on a smooth
    surface, and no partial move fixes it without denting the surface. If two or more of its
    faces are exposed it can simply go: its hidden faces become the surface and, the tet being
    flat after the move, hardly any volume is lost. Removal exposes further tets, so this repeats;
    each round removes vertex-disjoint tets only, so the manifold checks stay valid.
    spoiled: (m,) bool, the tet falls below the quality threshold after the full move.
    """
    faces = np.sort(tets[:, TET_FACES], axis=2)  # (m, 4, 3)
    _, inverse, face_count = _unique_rows(faces.reshape(-1, 3), n)
    # Every face, edge and tet the checks look at touches a vertex of a spoiled tet, so the
    # rounds only need that ring of tets (face counts stay global).
    touched = np.zeros(n, dtype=bool)
    touched[tets[spoiled]] = True
    ring = np.flatnonzero(touched[tets].any(axis=1))
    tets, faces, spoiled = tets[ring], faces[ring], spoiled[ring]
    face_id = inverse.reshape(-1, 4)[ring]
    alive = np.ones(len(ring), dtype=bool)
    priority = np.random.default_rng(0).permutation(len(ring)).astype(float)
    while True:
        exposed = (face_count[face_id] == 1) & alive[:, None]
        boundary_faces = faces[exposed]
        on_boundary = np.zeros(n, dtype=bool)
        on_boundary[boundary_faces] = True
        caps = alive & spoiled & on_boundary[tets].all(axis=1) & (exposed.sum(axis=1) >= 2)
        caps &= _removable_caps(tets, alive, exposed, boundary_faces, n)
        chosen = _vertex_disjoint(np.flatnonzero(caps), tets, n, priority)
        if chosen.size == 0:
            keep = np.ones(len(inverse) // 4, dtype=bool)
            keep[ring[~alive]] = False
            return keep
        alive[chosen] = False
        face_count -= np.bincount(face_id[chosen].ravel(), minlength=len(face_count))


def _fit_boundary(vertices: np.ndarray, tets: np.ndarray, project) -> tuple[np.ndarray, np.ndarray]:
    """Move the boundary nodes of a lattice mesh onto a surface without spoiling any tet.

    project: maps (k, 3) positions [m] to their (k, 3) surface points.
    Tets that the move would flatten are peeled off where harmless (`_peel_slivers`); any node of
    a remaining spoiled tet is held back part of the way (`_move_boundary`).
    Returns (vertices (n', 3) float64, tets (m', 4) int32), unused vertices removed.
    """
    nodes = _boundary_nodes(tets, len(vertices))
    targets = project(vertices[nodes])
    moved = vertices.copy()
    moved[nodes] = targets
    spoiled = _shape_quality(moved, tets) < _MIN_QUALITY
    if spoiled.any():
        # Peeling only exposes faces whose vertices are already boundary nodes, so the boundary
        # node set can only lose (now unused) vertices and the targets stay valid.
        vertices, tets, new_index = _compact(vertices, tets[_peel_slivers(tets, len(vertices), spoiled)])
        nodes = new_index[nodes]
        targets = targets[nodes >= 0]
        nodes = nodes[nodes >= 0]
    vertices, fraction = _move_boundary(vertices, tets, nodes, targets)
    held = int((fraction < 1).sum())
    if held:
        log.info(
            "%d of %d boundary nodes held back short of the surface to keep tets well shaped",
            held,
            len(nodes),
        )
    return vertices, tets


def _positive_triple(name: str, value, *, integer: bool = False) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.isfinite(array).all() or (array <= 0).any():
        what = "integers" if integer else "lengths [m]"
        raise MeshError(f"{name} must be 3 positive {what}, got {value!r}")
    if integer:
        if (array != np.round(array)).any():
            raise MeshError(f"{name} must be 3 positive integers, got {value!r}")
        return array.astype(int)
    return array


def _finite_point(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise MeshError(f"{name} must be a finite 3-vector [m], got {value!r}")
    return array


def box(size=(1.0, 1.0, 1.0), cells=(4, 4, 4), origin=(0.0, 0.0, 0.0)) -> TetMesh:
    """Axis-aligned box [origin, origin + size] [m] of cx*cy*cz cells, 6 Kuhn tets per cell.

    size: 3 positive lengths [m]; cells: 3 positive ints; origin: min corner [m].
    Conforming (every interior face shared by exactly two tets); 6*cx*cy*cz tets,
    (cx+1)(cy+1)(cz+1) nodes.
    """
    size = _positive_triple("box size", size)
    cells = _positive_triple("box cells", cells, integer=True)
    origin = _finite_point("box origin", origin)
    return validate(_lattice_points(origin, size, cells), _kuhn_tets(cells))


def graded_axis(lo: float, hi: float, cells: int, focus: float | None = None, ratio: float = 1.0) -> np.ndarray:
    """cells + 1 increasing coordinates from lo to hi [m].

    With `focus` in [lo, hi] and ratio > 1, cell sizes grow geometrically away from the focus, the
    outermost cell `ratio` times the one at the focus (cells split between the two sides in
    proportion to their lengths); ratio = 1 gives uniform spacing.
    """
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo) or int(cells) < 1 or not ratio >= 1.0:
        raise MeshError(f"graded axis needs lo < hi, cells >= 1 and ratio >= 1, got {lo}, {hi}, {cells}, {ratio}")
    cells = int(cells)
    if focus is None or ratio == 1.0:
        return lo + (hi - lo) * np.arange(cells + 1) / cells
    if not lo <= focus <= hi:
        raise MeshError(f"graded axis focus {focus} lies outside [{lo}, {hi}]")

    def side(length, n):  # n cells growing from the focus outwards
        if n == 0 or length == 0.0:
            return np.zeros(0)
        r = ratio ** (1.0 / max(n - 1, 1)) if n > 1 else 1.0
        h = r ** np.arange(n)
        return np.cumsum(h / h.sum() * length)

    left, right = focus - lo, hi - focus
    n_left = int(round(cells * left / (hi - lo)))
    n_left = min(max(n_left, 1 if left > 0 else 0), cells - (1 if right > 0 else 0))
    coords = np.concatenate([focus - side(left, n_left)[::-1], [focus], focus + side(right, cells - n_left)])
    coords[0], coords[-1] = lo, hi
    return np.unique(coords)


def tensor_box(xs, ys, zs) -> TetMesh:
    """Box on a tensor-product lattice with the given increasing node coordinates per axis [m]
    (e.g. from `graded_axis`), 6 Kuhn tets per cell."""
    axes = [np.asarray(a, dtype=float) for a in (xs, ys, zs)]
    for name, a in zip("xyz", axes):
        if a.ndim != 1 or a.shape[0] < 2 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
            raise MeshError(f"tensor_box {name} coordinates must be >= 2 finite, strictly increasing values")
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return validate(points, _kuhn_tets(np.array([a.shape[0] - 1 for a in axes])))


def fork_cells(prong_length: float, thickness: float, gap: float, base_length: float, cells_across: int) -> dict:
    """Lattice cells of each part of a `fork`: {"across", "gap", "base", "prong"}.

    The cell edge is h = thickness / cells_across, each part's count its length / h rounded; every
    part gets at least one cell, so the gap is always a whole number (>= 1) of lattice columns and
    no cube straddles it (a gap far thinner than h makes the base's cubes below it flat).
    """
    lengths = np.asarray((prong_length, thickness, gap, base_length), dtype=float)
    if not np.isfinite(lengths).all() or (lengths <= 0).any():
        raise MeshError(f"fork prong_length, thickness, gap, base_length must be positive lengths [m], got {lengths.tolist()}")
    if int(cells_across) != cells_across or cells_across < 1:
        raise MeshError(f"fork cells_across must be an integer >= 1, got {cells_across!r}")
    h = thickness / int(cells_across)
    gap_cells, base_cells, prong_cells = (max(1, int(round(length / h))) for length in (gap, base_length, prong_length))
    return {"across": int(cells_across), "gap": gap_cells, "base": base_cells, "prong": prong_cells}


def fork(prong_length: float, thickness: float, gap: float, base_length: float, cells_across: int = 4) -> TetMesh:
    """Tuning fork: two square prongs side by side, joined only by a base block [m].

    The base spans x in [0, base_length], the prongs x in [base_length, base_length + prong_length];
    each prong's section is thickness x thickness, prong A at y < 0 and prong B at y > 0 with a
    slot `gap` wide between them (y in [-gap/2, gap/2]), z centred on 0. Built as a tensor
    lattice (`fork_cells`: cells_across cubes across a prong, the slot in whole columns) whose
    slot cubes are dropped before the Kuhn split: no tet, edge or node lies in the slot, so the
    prongs are close in space but connected only through the base (the locality scene).
    """
    n = fork_cells(prong_length, thickness, gap, base_length, cells_across)
    L, t, g, b = (float(v) for v in (prong_length, thickness, gap, base_length))

    def axis(*parts):  # node coordinates of consecutive (lo, hi, cells) segments, shared ends once
        return np.concatenate([np.linspace(lo, hi, cells + 1)[k > 0:] for k, (lo, hi, cells) in enumerate(parts)])

    xs = axis((0.0, b, n["base"]), (b, b + L, n["prong"]))
    ys = axis((-g / 2 - t, -g / 2, n["across"]), (-g / 2, g / 2, n["gap"]), (g / 2, g / 2 + t, n["across"]))
    zs = axis((-t / 2, t / 2, n["across"]))
    cells = np.array([xs.shape[0] - 1, ys.shape[0] - 1, zs.shape[0] - 1])
    keep = np.ones(cells, dtype=bool)
    keep[n["base"]:, n["across"]:n["across"] + n["gap"], :] = False  # the slot
    points = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    return validate(*remove_unused_vertices(points, _kuhn_tets(cells, keep)))


def beam(length: float, width: float, height: float, cells=None, origin=None) -> TetMesh:
    """Box beam along +x: x in [0, length], centred on the x axis in y (width) and z (height) [m].

    cells: (nx, ny, nz); None picks near-cubic cells with 4 across the thinner side.
    origin: where the centre of the x = 0 end face goes [m] (default (0, 0, 0)); the cantilever
    scene clamps that face.
    """
    size = _positive_triple("beam (length, width, height)", (length, width, height))
    if cells is None:
        spacing = size[1:].min() / 4
        cells = np.maximum(np.rint(size / spacing), 1).astype(int)
    start = np.zeros(3) if origin is None else _finite_point("beam origin", origin)
    return box(size, cells, start - np.array([0.0, size[1] / 2, size[2] / 2]))


def sphere(radius: float, cells_across: int, center=(0.0, 0.0, 0.0)) -> TetMesh:
    """Ball of `radius` [m] about `center`: lattice cubes of edge 2*radius/cells_across whose
    centre is inside, Kuhn-split, boundary nodes projected radially onto the sphere.

    Tets whose four vertices all end up on the sphere would be slivers; where two or more of
    their faces are exposed they are peeled off first. Any node that would still bring a tet
    below shape quality 0.1 (a lattice tet has 0.66) is held back part of the way, so every tet
    stays positive. Measured (2-core CPU, numpy):

        cells_across   tets      nodes    held-back / boundary nodes   volume error   build
        12             4,944     1,111    0 / 500                      -1.55 %        0.03 s
        22             31,908    6,277    36 / 1,748                   -0.48 %        0.14 s
        38             167,664   30,725   0 / 5,216                    -0.15 %        0.7 s

    Held-back nodes stay within 0.18 cell of the sphere. The volume is short of 4/3 pi r^3 by
    O(h^2) because the boundary faces are chords. `cells_for_tet_count(t, fill=pi/6)` picks
    cells_across for about t tets (peeling removes 10 % of them at 12 across, 3 % at 38).
    """
    if not (np.isfinite(radius) and radius > 0):
        raise MeshError(f"sphere radius must be a positive length [m], got {radius!r}")
    if int(cells_across) != cells_across or cells_across < 2:
        raise MeshError(f"sphere cells_across must be an integer >= 2, got {cells_across!r}")
    center = _finite_point("sphere center", center)
    cells = np.full(3, int(cells_across))
    spacing = 2.0 * radius / cells_across
    origin = center - radius
    inside = np.linalg.norm(_cube_centres(origin, spacing, cells) - center, axis=1) < radius
    vertices, tets = _voxel_mesh(origin, spacing, inside.reshape(cells))

    def onto_sphere(points: np.ndarray) -> np.ndarray:
        offsets = points - center
        return center + radius * offsets / np.linalg.norm(offsets, axis=1, keepdims=True)

    return validate(*_fit_boundary(vertices, tets, onto_sphere))


def cells_for_tet_count(
    target: float, aspect=(1.0, 1.0, 1.0), tets_per_cell: int = 6, fill: float = 1.0
) -> tuple[int, int, int]:
    """Integer lattice cells (nx, ny, nz) with tets_per_cell*nx*ny*nz*fill close to `target`.

    aspect: the box's side ratios (any scale), so cells come out near-cubic.
    fill: fraction of the lattice cells kept, e.g. pi/6 for a ball in its bounding cube.
    Among the rounded guess and its +-1 neighbours, picks the best trade of count error against
    departure from cubic cells (both as log ratios).
    """
    aspect = np.asarray(aspect, dtype=float)
    if aspect.shape != (3,) or not np.isfinite(aspect).all() or (aspect <= 0).any():
        raise MeshError(f"aspect must be 3 positive numbers, got {aspect.tolist()!r}")
    if not (np.isfinite(target) and target > 0):
        raise MeshError(f"target tet count must be positive, got {target!r}")
    if not (0 < fill <= 1):
        raise MeshError(f"fill must be in (0, 1], got {fill!r}")
    cubes = target / (tets_per_cell * fill)
    guess = np.maximum(np.rint(aspect * (cubes / aspect.prod()) ** (1 / 3)), 1).astype(int)
    steps = np.array(list(np.ndindex(3, 3, 3))) - 1
    candidates = np.unique(np.maximum(guess + steps, 1), axis=0)
    count_error = np.abs(np.log(candidates.prod(axis=1) / cubes))
    cell_shape = np.log(aspect / candidates)  # log of each cell side, up to a common scale
    shape_error = cell_shape.max(axis=1) - cell_shape.min(axis=1)
    best = candidates[np.argmin(count_error + shape_error)]
    return tuple(int(c) for c in best)


# --------------------------------------------------------------------------------------------
# Surfaces and files
# --------------------------------------------------------------------------------------------


def _read_surface(surface) -> tuple[trimesh.Trimesh, str]:
    """(the surface as a trimesh, a name for messages) from a path or a trimesh."""
    if isinstance(surface, trimesh.Trimesh):
        return surface, "(trimesh)"
    name = str(surface)
    if not Path(surface).is_file():
        raise MeshError(f"surface file {name} does not exist")
    try:
        mesh = trimesh.load(surface, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise MeshError(f"surface file {name} could not be read: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(f"surface file {name} contains no triangle mesh")
    return mesh, name


def _closed_surface(surface) -> tuple[trimesh.Trimesh, str]:
    """The surface as a welded trimesh copy and a name for messages; MeshError unless it is
    non-empty, finite and closed."""
    mesh, name = _read_surface(surface)
    if len(mesh.faces) == 0:
        raise MeshError(f"surface {name} has no triangles")
    vertices = np.asarray(mesh.vertices)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise MeshError(f"surface {name}: vertices[{i}] is not finite: {vertices[i].tolist()}")
    # An STL-style triangle soup only shows as closed once coincident vertices are welded.
    mesh = mesh.copy()
    mesh.merge_vertices()
    if not mesh.is_watertight:
        _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
        raise MeshError(
            f"surface {name} is not closed (watertight): {int((counts == 1).sum())} boundary edges, "
            f"{int((counts > 2).sum())} edges shared by more than two faces"
        )
    return mesh, name


def _inside_lattice(
    mesh: trimesh.Trimesh, origin: np.ndarray, spacing: float, cells: np.ndarray
) -> np.ndarray:
    """(cx, cy, cz) bool: which lattice cube centres lie inside the closed surface `mesh`.

    Casting one ray per lattice line (instead of one per point, as `Trimesh.contains` does) and
    counting crossings before each centre is far faster: axis-aligned rays have thin bounding
    boxes, so the ray/triangle search sees few candidates. A line through a surface edge or
    vertex can miscount, so the three axis directions vote.
    """
    centres = [origin[a] + spacing * (np.arange(cells[a]) + 0.5) for a in range(3)]
    votes = np.zeros(tuple(cells), dtype=np.int8)
    tolerance = 1e-9 * spacing
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        grid_u, grid_v = np.meshgrid(centres[u], centres[v], indexing="ij")
        starts = np.zeros((grid_u.size, 3))
        starts[:, u], starts[:, v] = grid_u.ravel(), grid_v.ravel()
        starts[:, axis] = mesh.bounds[0, axis] - spacing  # outside the surface
        directions = np.zeros_like(starts)
        directions[:, axis] = 1.0
        hits, ray, _ = mesh.ray.intersects_location(starts, directions, multiple_hits=True)
        depth = hits[:, axis] - starts[ray, axis]
        order = np.lexsort((depth, ray))
        ray, depth = ray[order], depth[order]
        # A crossing at a shared edge is reported once per triangle: keep one.
        repeat = np.r_[False, (ray[1:] == ray[:-1]) & (np.diff(depth) < tolerance)]
        ray, depth = ray[~repeat], depth[~repeat]
        # Crossings before a centre = hits sorted before it in (ray, depth) order, minus the
        # hits of earlier rays; one sorted key array gives both through searchsorted.
        span = 4.0 * (mesh.bounds[1, axis] - mesh.bounds[0, axis] + 2 * spacing)
        keys = ray * span + depth
        ray_of_centre = np.arange(grid_u.size)[:, None]
        centre_depth = (centres[axis] - starts[0, axis])[None, :]
        before = np.searchsorted(keys, ray_of_centre * span + centre_depth)
        before -= np.searchsorted(keys, ray_of_centre * span)
        inside = (before % 2 == 1).reshape(cells[u], cells[v], cells[axis])
        votes += np.moveaxis(inside, 2, axis).astype(np.int8)
    return votes >= 2


def from_surface(
    surface, *, cell_size: float | None = None, cells_across: int = 20, snap: bool = True
) -> TetMesh:
    """Tetrahedralize the inside of a closed triangle surface on a cubic lattice.

    surface: path of a surface file (read by trimesh, force="mesh") or a `trimesh.Trimesh` [m].
    cell_size: lattice cube edge [m]; default longest bounding-box side / cells_across.
    snap: move boundary nodes to the closest surface point (held back where a tet would be
    spoiled, as in `sphere`); without it the result is the staircase of kept cubes.
    Cubes whose centre is inside the surface are kept, plus the few that make the kept set's
    boundary a 2-manifold (no cubes touching only along an edge or at a corner).
    Raises MeshError for an open or non-finite surface, or one too thin for the lattice.
    """
    mesh, name = _closed_surface(surface)
    lo, hi = mesh.bounds
    extent = hi - lo
    spacing = float(extent.max() / cells_across) if cell_size is None else float(cell_size)
    if not (np.isfinite(spacing) and spacing > 0):
        raise MeshError(f"cell_size must be a positive length [m], got {spacing!r}")
    # Centre the lattice on the box so any overhang is the same on both sides.
    cells = np.maximum(np.ceil(extent / spacing - 1e-9), 1).astype(int)
    origin = (lo + hi) / 2 - spacing * cells / 2
    inside = _inside_lattice(mesh, origin, spacing, cells)
    if not inside.any():
        raise MeshError(
            f"surface {name}: no lattice cube centre (cell_size {spacing:.3g} m) lies inside; "
            "use a smaller cell_size"
        )
    vertices, tets = _voxel_mesh(origin, spacing, inside)
    if snap:
        def onto_surface(points: np.ndarray) -> np.ndarray:
            return trimesh.proximity.closest_point(mesh, points)[0]

        vertices, tets = _fit_boundary(vertices, tets, onto_surface)
    return validate(vertices, tets)


def _tetra_cells(mesh: meshio.Mesh) -> np.ndarray:
    """(m, 4) int array of all "tetra" cell blocks of a meshio mesh; MeshError if there are none."""
    blocks = [np.asarray(block.data) for block in mesh.cells if block.type == "tetra"]
    if not blocks:
        found = sorted({block.type for block in mesh.cells}) or ["no cells"]
        raise MeshError(f"no tetra cells (found: {', '.join(found)})")
    return np.concatenate(blocks)


def load(path: str | Path) -> TetMesh:
    """Read a tet mesh file through meshio, or tetrahedralize a surface file.

    Tet formats: Gmsh .msh (2.2 and 4.x), VTK .vtk / .vtu, TetGen .node/.ele (either path; the
    other file must sit beside it), MEDIT .mesh, and anything else meshio reads. Only "tetra"
    cells are used; triangles, lines etc. in the file are ignored, and so are vertices no tet
    uses. Surface extensions (`SURFACE_EXTENSIONS`) go to `from_surface` with its defaults.
    The tets must pass `validate` (inverted ones are reoriented) and `check_conforming` (no
    folded or duplicate tets, no face shared by three); MeshError otherwise.
    """
    path = Path(path)
    if path.suffix.lower() in SURFACE_EXTENSIONS:
        return from_surface(path)
    required = [path]
    if path.suffix.lower() in (".node", ".ele"):  # TetGen splits one mesh over two files
        required = [path.with_suffix(".node"), path.with_suffix(".ele")]
    for file in required:
        if not file.is_file():
            raise MeshError(f"mesh file {file} does not exist")
    try:
        mesh = meshio.read(path)
    except SystemExit:
        # meshio reports "no reader accepted this file" by calling sys.exit().
        raise MeshError(f"mesh file {path} could not be read by meshio (no reader took it)") from None
    except Exception as exc:
        raise MeshError(f"mesh file {path} could not be read by meshio: {exc}") from exc
    try:
        checked = validate(mesh.points, _tetra_cells(mesh))
        check_conforming(checked)
    except MeshError as exc:
        raise MeshError(f"mesh file {path}: {exc}") from None
    if len(np.unique(checked.tets)) == checked.node_count:
        return checked
    # Files often carry geometry points no tet uses; as nodes they would have no mass.
    return validate(*remove_unused_vertices(checked.vertices, checked.tets))
