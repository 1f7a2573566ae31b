"""Tetrahedral meshes: the `TetMesh` container and its validation.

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

from dataclasses import dataclass
from functools import cached_property
import logging
from pathlib import Path

import meshio
import numpy as np
import scipy.sparse
import trimesh

from gfem_sim.errors import MeshError

__all__ = ["TET_EDGE_PAIRS", "TET_FACES", "SURFACE_EXTENSIONS", "TetMesh", "validate", "check_conforming", "remove_unused_vertices"]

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
