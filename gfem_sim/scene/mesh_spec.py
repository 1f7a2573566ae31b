"""A scene's `mesh:` block: generated shapes sized to a tet-count target, or mesh files from allowed folders."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from gfem_sim.errors import GfemError, SceneError
import gfem_sim.mesh as meshes
from gfem_sim.scene import fields
from gfem_sim.scene.selectors import select_nodes


MAX_CELLS_ACROSS = 400
"""Largest `mesh.cells_across` of a surface file (the lattice is cells_across^3 cubes at most)."""
DATA_PATH_ENV = "GFEM_DATA_PATH"
"""Environment variable: extra folders (os.pathsep-separated) scene mesh files may come from."""




def _cells(target: int, *, aspect=(1.0, 1.0, 1.0), fill: float = 1.0, where: str = "mesh",
           tets_per_cell: int = 6) -> tuple[int, int, int]:
    """Lattice cells for about `target` tets; SceneError where the shape is so elongated that
    one cell across its thinnest side already means far more tets than asked for."""
    cells = meshes.cells_for_tet_count(target, aspect=aspect, fill=fill, tets_per_cell=tets_per_cell)
    count = tets_per_cell * fill * float(np.prod(np.asarray(cells, dtype=float)))
    if count > 4.0 * target + 10_000:
        raise SceneError(
            f"{where}: side ratios {', '.join(f'{a:.3g}' for a in aspect)} are too extreme for resolution {target}: "
            f"the lattice would have about {count:.3g} tets")
    return cells


def _fork_tets(cells: dict) -> tuple[int, int]:
    """(tets, tets of the whole lattice with the slot filled) of a fork with these part cells."""
    n, gap, base, prong = cells["across"], cells["gap"], cells["base"], cells["prong"]
    kept = base * (2 * n + gap) * n + 2 * prong * n * n
    return 6 * kept, 6 * (base + prong) * (2 * n + gap) * n


def _fork_cells_across(target: int, prong_length, thickness, gap, base_length) -> int:
    """Cells across a prong for about `target` tets (the closest count, as a log ratio);
    SceneError where even one cell across means far more tets than asked for (as `_cells`), or a
    lattice (the slot's cubes are allocated before they are dropped) ten times larger still."""
    def tets(n):
        return _fork_tets(meshes.fork_cells(prong_length, thickness, gap, base_length, n))

    n = 1
    while tets(n)[0] < target:  # tets grow at least like n^2, so this ends by n ~ sqrt(target)
        n += 1
    if n > 1 and math.log(target / tets(n - 1)[0]) < math.log(tets(n)[0] / target):
        n -= 1
    kept, lattice = tets(n)
    limit = 4.0 * target + 10_000
    if kept > limit or lattice > 10.0 * limit:
        raise SceneError(
            f"mesh: fork prong_length, thickness, gap, base_length {prong_length:.3g}, {thickness:.3g}, {gap:.3g}, "
            f"{base_length:.3g} are too extreme for resolution {target}: the lattice would have about {lattice:.3g} tets")
    return n


def build_mesh(spec: dict, target: int, base: Path) -> meshes.TetMesh:
    kind = fields.string(fields.require(spec, "type", "mesh"), "mesh.type", ("beam", "box", "sphere", "fork", "file"))
    if kind in ("beam", "box"):  # lattices: each cube split into `mesh.split` tets
        split = fields.string(spec.get("split", "kuhn"), "mesh.split", tuple(meshes.SPLITS))
    if kind == "beam":
        fields.mapping(spec, "mesh", {"type", "length", "width", "height", "split"})
        L, W, H = (fields.length(fields.require(spec, k, "mesh"), f"mesh.{k}") for k in ("length", "width", "height"))
        return meshes.beam(L, W, H, cells=_cells(target, aspect=(L, W, H), tets_per_cell=meshes.SPLITS[split]), split=split)
    if kind == "box":
        fields.mapping(spec, "mesh", {"type", "size", "origin", "remove", "grading", "split"})
        size = fields.vector3(fields.require(spec, "size", "mesh"), "mesh.size")
        if np.any(size <= 0):
            raise SceneError(f"mesh.size must be positive, got {size.tolist()}")
        for i in range(3):
            fields.length(size[i], f"mesh.size[{i}]")
        origin = fields.point(spec.get("origin", [0, 0, 0]), "mesh.origin")
        cells = _cells(target, aspect=tuple(size), tets_per_cell=meshes.SPLITS[split])
        if "grading" in spec:
            # Cells shrink towards a focus point (where a tool touches), growing `ratio`-fold outwards.
            g = fields.mapping(spec["grading"], "mesh.grading", {"focus", "ratio"})
            focus = fields.vector3(fields.require(g, "focus", "mesh.grading"), "mesh.grading.focus")
            ratio = fields.number(g.get("ratio", 4.0), "mesh.grading.ratio", minimum=1.0, maximum=1.0e6)
            axes = [meshes.graded_axis(origin[i], origin[i] + size[i], cells[i], focus[i], ratio) for i in range(3)]
            box = meshes.tensor_box(*axes, split=split)
        else:
            box = meshes.box(size, cells, origin, split)
        return _remove_tets(box, spec.get("remove", []))
    if kind == "fork":
        fields.mapping(spec, "mesh", {"type", "prong_length", "thickness", "gap", "base_length"})
        dims = [fields.length(fields.require(spec, k, "mesh"), f"mesh.{k}") for k in ("prong_length", "thickness", "gap", "base_length")]
        return meshes.fork(*dims, cells_across=_fork_cells_across(target, *dims))
    if kind == "sphere":
        fields.mapping(spec, "mesh", {"type", "radius", "center"})
        r = fields.length(fields.require(spec, "radius", "mesh"), "mesh.radius")
        center = fields.point(spec.get("center", [0, 0, 0]), "mesh.center")
        cells = _cells(target, fill=math.pi / 6.0)[0]
        return meshes.sphere(r, max(cells, 2), center)
    # kind == "file"
    fields.mapping(spec, "mesh", {"type", "path", "cells_across"})
    raw = fields.require(spec, "path", "mesh")
    surface = isinstance(raw, str) and Path(raw).suffix.lower() in meshes.SURFACE_EXTENSIONS
    if "cells_across" in spec and not surface:
        raise SceneError(f"mesh.cells_across applies to surface files ({', '.join(sorted(meshes.SURFACE_EXTENSIONS))}) only")
    path = _mesh_path(raw, base)
    try:
        if surface:
            cells = spec.get("cells_across")
            if cells is None:
                cells = _cells(target, fill=0.5)[0]
            cells = fields.number(cells, "mesh.cells_across", integer=True, minimum=2, maximum=MAX_CELLS_ACROSS)
            return meshes.from_surface(path, cells_across=cells)
        mesh = meshes.load(path)
    except SceneError:
        raise
    except GfemError as exc:
        raise SceneError(f"mesh.path {raw!r}: {exc}") from None
    return mesh


def allowed_mesh_folders(base: Path | None = None) -> list[Path]:
    """The folders a scene's mesh files may come from: the scene file's own folder `base`
    (with its subfolders) and each folder of $GFEM_DATA_PATH, all resolved."""
    folders = [] if base is None else [Path(base).resolve()]
    for entry in os.environ.get(DATA_PATH_ENV, "").split(os.pathsep):
        if entry.strip():
            try:
                folders.append(Path(entry).expanduser().resolve())
            except (OSError, RuntimeError, ValueError):
                continue  # an unusable entry allows nothing
    return list(dict.fromkeys(folders))


def _inside(path: Path, folders: list[Path]) -> bool:
    return any(path == folder or path.is_relative_to(folder) for folder in folders)


def _mesh_path(raw, base: Path) -> Path:
    """The mesh file `raw` names (see the module docstring), as found in an allowed folder but
    not resolved; SceneError if it resolves outside the allowed folders or is not there."""
    if not isinstance(raw, str) or not raw.strip():
        raise SceneError(f"mesh.path must be a non-empty string (a file path), got {fields.show(raw)}")
    if "\0" in raw:
        raise SceneError(f"mesh.path {fields.show(raw)} contains a NUL character")
    folders = allowed_mesh_folders(base)
    allowed = ", ".join(str(f) for f in folders)
    given = Path(raw)
    candidates = [given] if given.is_absolute() else [folder / given for folder in folders]
    try:
        for candidate in candidates:
            resolved = candidate.resolve()
            if not _inside(resolved, folders):
                raise SceneError(
                    f"mesh.path {raw!r} resolves to {resolved}, outside the allowed folders ({allowed}); "
                    f"keep mesh files in the scene file's folder (or below it) or add their folder to ${DATA_PATH_ENV}")
            if candidate.suffix.lower() in (".node", ".ele"):  # TetGen: the other half is read too
                for partner in (candidate.with_suffix(".node"), candidate.with_suffix(".ele")):
                    partner_resolved = partner.resolve()
                    if not _inside(partner_resolved, folders):
                        raise SceneError(
                            f"mesh.path {raw!r}: {partner.name} resolves to {partner_resolved}, outside the "
                            f"allowed folders ({allowed})")
            if resolved.exists():
                return candidate  # as named: its suffix picks the reader, even through a symlink
    except (OSError, RuntimeError, ValueError) as exc:  # too long, a symlink loop, ...
        raise SceneError(f"mesh.path {raw!r} cannot be resolved: {exc}") from None
    raise SceneError(f"mesh.path {raw!r}: no such file (looked in {allowed})")


def _remove_tets(mesh: meshes.TetMesh, selectors) -> meshes.TetMesh:
    """The mesh without the tets whose centroid lies in any of the regions (notches, holes)."""
    if not isinstance(selectors, list):
        raise SceneError("mesh.remove must be a list of region selectors")
    if not selectors:
        return mesh
    centroids = mesh.vertices[mesh.tets].mean(axis=1)
    drop = np.zeros(mesh.tet_count, bool)
    for i, selector in enumerate(selectors):
        drop |= select_nodes(centroids, selector, f"mesh.remove[{i}]")
    if drop.all():
        raise SceneError("mesh.remove removes every tet")
    vertices, tets = meshes.remove_unused_vertices(mesh.vertices, mesh.tets[~drop])
    return meshes.validate(vertices, tets)
