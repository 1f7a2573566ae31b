"""Lattices of cubes split into tets (6 Kuhn tets, or 5 tets mirrored cube to cube), voxel meshes and
boundary fitting onto a true surface."""

from __future__ import annotations

from itertools import permutations
import logging

import numpy as np

from gfem_sim.errors import MeshError
from gfem_sim.mesh.tetmesh import (TET_FACES, _boundary_nodes, _compact, _frozen, _shape_quality, _unique_rows,
                                   remove_unused_vertices)

__all__ = ["SPLITS", "cube_centres", "fit_boundary", "lattice_points", "lattice_tets", "voxel_mesh"]

log = logging.getLogger("gfem.mesh")

# A lattice tet has shape quality 0.66 (see `tetmesh._shape_quality`); a boundary move may lower it to this.
_MIN_QUALITY = 0.1
# Boundary nodes that would spoil a tet retreat towards their lattice position in this many steps.
_RETREAT_STEPS = 4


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

# The 5-tet split: four corner tets and a central one on the corners 100, 010, 001, 111, positively
# oriented; odd cubes (i + j + k odd) take it mirrored in x, so that every shared face is cut along
# the same diagonal from both sides.
_FIVE_CORNERS = _frozen(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                  [[1, 1, 0], [0, 1, 0], [1, 0, 0], [1, 1, 1]],
                                  [[1, 0, 1], [1, 0, 0], [0, 0, 1], [1, 1, 1]],
                                  [[0, 1, 1], [0, 0, 1], [0, 1, 0], [1, 1, 1]],
                                  [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]]))
_FIVE_MIRRORED = _frozen(np.concatenate([1 - _FIVE_CORNERS[..., :1], _FIVE_CORNERS[..., 1:]], axis=-1)[:, [0, 2, 1, 3]])

SPLITS = {"kuhn": 6, "five": 5}
"""How a lattice cube becomes tets, and how many: "kuhn" (the 6 tets about the main diagonal, the
same in every cube) or "five" (5 tets, mirrored from cube to cube). The five-tet split has no
preferred diagonal and fewer tets per node, so it is less stiff in bending and near
incompressibility (docs/accuracy.md)."""


def lattice_points(origin: np.ndarray, size: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """((cx+1)(cy+1)(cz+1), 3) float64 lattice nodes [m], x-major; the far corner is exact."""
    axes = [origin[i] + size[i] * (np.arange(cells[i] + 1) / cells[i]) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def lattice_tets(cells: np.ndarray, keep: np.ndarray | None = None, split: str = "kuhn") -> np.ndarray:
    """(SPLITS[split] * kept cubes, 4) int32 tets of the kept cubes of a (cx, cy, cz) lattice.

    keep: optional (cx, cy, cz) bool mask of cubes to split; all cubes when None.
    split: a `SPLITS` name.
    """
    if split not in SPLITS:
        raise MeshError(f"split is {split!r}; allowed: {', '.join(SPLITS)}")
    cx, cy, cz = (int(c) for c in cells)
    strides = np.array([(cy + 1) * (cz + 1), cz + 1, 1])
    i, j, k = np.meshgrid(np.arange(cx), np.arange(cy), np.arange(cz), indexing="ij")
    cube_origin = i * strides[0] + j * strides[1] + k
    odd = (i + j + k) % 2 == 1
    if keep is not None:
        cube_origin, odd = cube_origin[keep], odd[keep]
    cube_origin, odd = cube_origin.ravel(), odd.ravel()
    if split == "kuhn":
        offsets = (_KUHN_CORNERS @ strides)[None]  # (1, 6, 4)
    else:
        offsets = np.where(odd[:, None, None], (_FIVE_MIRRORED @ strides)[None], (_FIVE_CORNERS @ strides)[None])
    return (cube_origin[:, None, None] + offsets).reshape(-1, 4).astype(np.int32)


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


def voxel_mesh(origin: np.ndarray, spacing: float, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kuhn-split the kept cubes of a lattice of cubes of edge `spacing` [m] from `origin`.

    keep: (cx, cy, cz) bool. Returns (vertices (n, 3) float64 [m], tets (m, 4) int32), unused
    lattice nodes removed.
    """
    keep = _fill_pinches(keep)
    cells = np.array(keep.shape)
    vertices = lattice_points(origin, spacing * cells, cells)
    return remove_unused_vertices(vertices, lattice_tets(cells, keep))


def cube_centres(origin: np.ndarray, spacing: float, cells: np.ndarray) -> np.ndarray:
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


def fit_boundary(vertices: np.ndarray, tets: np.ndarray, project) -> tuple[np.ndarray, np.ndarray]:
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
