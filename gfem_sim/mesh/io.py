"""Reading tet meshes (meshio) and surface files (trimesh) into a checked ."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from gfem_sim.errors import MeshError
from gfem_sim.mesh.from_surface import from_surface
from gfem_sim.mesh.tetmesh import SURFACE_EXTENSIONS, check_conforming, remove_unused_vertices, TetMesh, validate

__all__ = ["load"]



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
