"""Mesh generators on lattices of cubes split into tets: box, graded and tensor boxes, beam, fork, sphere; tet-count targets."""

from __future__ import annotations

import numpy as np

from gfem_sim.errors import MeshError
from gfem_sim.mesh.lattice import cube_centres, fit_boundary, lattice_points, lattice_tets, voxel_mesh
from gfem_sim.mesh.tetmesh import remove_unused_vertices, TetMesh, validate

__all__ = ["box", "graded_axis", "tensor_box", "fork", "fork_cells", "beam", "sphere", "cells_for_tet_count"]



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


def box(size=(1.0, 1.0, 1.0), cells=(4, 4, 4), origin=(0.0, 0.0, 0.0), split: str = "kuhn") -> TetMesh:
    """Axis-aligned box [origin, origin + size] [m] of cx*cy*cz cells, each split into tets.

    size: 3 positive lengths [m]; cells: 3 positive ints; origin: min corner [m]; split: a
    `lattice.SPLITS` name (6 Kuhn tets per cell, or 5). Conforming (every interior face shared
    by exactly two tets); SPLITS[split]*cx*cy*cz tets, (cx+1)(cy+1)(cz+1) nodes.
    """
    size = _positive_triple("box size", size)
    cells = _positive_triple("box cells", cells, integer=True)
    origin = _finite_point("box origin", origin)
    return validate(lattice_points(origin, size, cells), lattice_tets(cells, split=split))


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


def tensor_box(xs, ys, zs, split: str = "kuhn") -> TetMesh:
    """Box on a tensor-product lattice with the given increasing node coordinates per axis [m]
    (e.g. from `graded_axis`), each cell split into tets as `box` does."""
    axes = [np.asarray(a, dtype=float) for a in (xs, ys, zs)]
    for name, a in zip("xyz", axes):
        if a.ndim != 1 or a.shape[0] < 2 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
            raise MeshError(f"tensor_box {name} coordinates must be >= 2 finite, strictly increasing values")
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return validate(points, lattice_tets(np.array([a.shape[0] - 1 for a in axes]), split=split))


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
    return validate(*remove_unused_vertices(points, lattice_tets(cells, keep)))


def beam(length: float, width: float, height: float, cells=None, origin=None, split: str = "kuhn") -> TetMesh:
    """Box beam along +x: x in [0, length], centred on the x axis in y (width) and z (height) [m].

    cells: (nx, ny, nz); None picks near-cubic cells with 4 across the thinner side.
    origin: where the centre of the x = 0 end face goes [m] (default (0, 0, 0)); the cantilever
    scene clamps that face. split: how cells become tets, as in `box`.
    """
    size = _positive_triple("beam (length, width, height)", (length, width, height))
    if cells is None:
        spacing = size[1:].min() / 4
        cells = np.maximum(np.rint(size / spacing), 1).astype(int)
    start = np.zeros(3) if origin is None else _finite_point("beam origin", origin)
    return box(size, cells, start - np.array([0.0, size[1] / 2, size[2] / 2]), split)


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
    inside = np.linalg.norm(cube_centres(origin, spacing, cells) - center, axis=1) < radius
    vertices, tets = voxel_mesh(origin, spacing, inside.reshape(cells))

    def onto_sphere(points: np.ndarray) -> np.ndarray:
        offsets = points - center
        return center + radius * offsets / np.linalg.norm(offsets, axis=1, keepdims=True)

    return validate(*fit_boundary(vertices, tets, onto_sphere))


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
