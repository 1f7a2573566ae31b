"""Tetrahedral meshes [m]: the checked, immutable `TetMesh` (tetmesh), lattices of split cubes and boundary
fitting (lattice), generators (box, beam, sphere, fork, ...), tetrahedralizing closed surfaces
(from_surface), and files through meshio (io)."""

from gfem_sim.mesh.from_surface import from_surface
from gfem_sim.mesh.generators import beam, box, cells_for_tet_count, fork, fork_cells, graded_axis, sphere, tensor_box
from gfem_sim.mesh.io import load
from gfem_sim.mesh.lattice import SPLITS
from gfem_sim.mesh.tetmesh import (SURFACE_EXTENSIONS, TET_EDGE_PAIRS, TET_FACES, check_conforming,
                                   remove_unused_vertices, TetMesh, validate)

__all__ = ["SPLITS", "SURFACE_EXTENSIONS", "TET_EDGE_PAIRS", "TET_FACES", "TetMesh", "beam", "box", "cells_for_tet_count",
           "check_conforming", "fork", "fork_cells", "from_surface", "graded_axis", "load", "remove_unused_vertices",
           "sphere", "tensor_box", "validate"]
