"""Tetrahedralize the inside of a closed triangle surface on a cubic lattice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from gfem_sim.errors import MeshError
from gfem_sim.mesh.lattice import fit_boundary, voxel_mesh
from gfem_sim.mesh.tetmesh import TetMesh, validate

__all__ = ["from_surface"]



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
    vertices, tets = voxel_mesh(origin, spacing, inside)
    if snap:
        def onto_surface(points: np.ndarray) -> np.ndarray:
            return trimesh.proximity.closest_point(mesh, points)[0]

        vertices, tets = fit_boundary(vertices, tets, onto_surface)
    return validate(vertices, tets)
