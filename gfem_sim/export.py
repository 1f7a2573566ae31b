"""Writing results to files: the watertight visual surface (trimesh) and the deformed tet mesh
with its damage and plastic strain (meshio; it loads back as a scene mesh)."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from gfem_sim.errors import MeshError
from gfem_sim.mesh.tetmesh import TetMesh
from gfem_sim.visual import SURFACE_FORMATS, _checked_damage, _checked_mesh, _checked_positions, VisualSurface

__all__ = ["export_surface", "export_tet_mesh"]


def export_surface(path, surface: VisualSurface, positions) -> None:
    """Write the surface at `positions` [m] with trimesh; the format follows the extension
    (`SURFACE_FORMATS`: .obj, .ply, .stl). Coincident vertex copies are kept apart (process=False),
    so a reader that does not merge vertices gets the same vertex and face counts back."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SURFACE_FORMATS:
        raise MeshError(f"path {str(path)!r}: surface format must be one of {sorted(SURFACE_FORMATS)}")
    if not isinstance(surface, VisualSurface):
        raise MeshError(f"surface must be a VisualSurface, got {type(surface).__name__}")
    surface.to_trimesh(positions).export(path, file_type=SURFACE_FORMATS[suffix])


def export_tet_mesh(path, mesh: TetMesh, positions, damaged=None, plastic_strain=None) -> None:
    """Write the deformed tet mesh with meshio (format from the extension, e.g. .vtu, .vtk, .msh).

    positions: (n, 3) node positions [m]. damaged: optional (E,) bool over mesh.edges.
    Point data "displacement" (n, 3) [m]; cell data "damaged_edges" (m,) int32, the number of
    damaged edges of each tet (0 everywhere without `damaged`); with `plastic_strain` (m,) also
    cell data "plastic_strain" (the accumulated equivalent plastic strain, plasticity.py).
    """
    mesh = _checked_mesh(mesh)
    positions = _checked_positions(positions, mesh.node_count)
    damage = _checked_damage(mesh, damaged)
    count = damage[mesh.tet_edges].sum(axis=1).astype(np.int32)
    out = meshio.Mesh(
        positions,
        [("tetra", mesh.tets)],
        point_data={"displacement": positions - mesh.vertices},
        cell_data={"damaged_edges": [count]},
    )
    if plastic_strain is not None:
        alpha = np.asarray(plastic_strain, np.float64)
        if alpha.shape != (mesh.tet_count,):
            raise MeshError(f"plastic_strain has shape {alpha.shape}, expected ({mesh.tet_count},)")
        out.cell_data["plastic_strain"] = [alpha]
    try:
        meshio.write(path, out)
    except SystemExit:  # meshio exits when it cannot deduce the format from the extension
        raise MeshError(f"path {str(path)!r}: meshio cannot write this format") from None
    except (KeyError, ValueError) as exc:
        raise MeshError(f"path {str(path)!r}: meshio cannot write this file: {exc}") from exc
