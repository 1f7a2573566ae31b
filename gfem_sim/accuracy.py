"""Runs that cannot be accurate by construction: the mesh checked against what it is asked to resolve.

Two checks, each against a limit measured on the built-in scenes (docs/accuracy.md):

- contact: a tool pressed `depth` into the surface touches a patch about 2 sqrt(R d) across (Hertz);
  spanning fewer than `MIN_CONTACT_CELLS` surface cells, the contact force jumps by tens of percent
  as single nodes come into contact, whatever the solver does.
- bending: linear tets lock in bending, so a beam (a scene measuring `tip_deflection`) comes out too
  stiff; with fewer than `MIN_BENDING_CELLS[split]` cells across its thinner side the tip falls more
  than 10 % short of beam theory.

`accuracy_warnings` returns one sentence per failed check, saying what to change.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_BENDING_CELLS", "MIN_CONTACT_CELLS", "accuracy_warnings", "beam_cells_across", "contact_cells_across",
           "surface_cell_size"]

MIN_CONTACT_CELLS = 3.0
"""Fewest surface cells across the contact patch's diameter for a force within about 10 %."""
MIN_BENDING_CELLS = {"kuhn": 7, "five": 5}
"""Fewest cells across a beam's thinner side for a tip deflection within 10 %, per `mesh.split`."""


def surface_cell_size(mesh, point) -> float:
    """Size [m] of the surface cells at the boundary node nearest `point` [m]: sqrt(2 A), A the mean
    area of the boundary triangles at that node (a lattice square's half has A = h^2 / 2)."""
    faces = mesh.boundary_faces
    X = mesh.vertices
    nodes = mesh.boundary_nodes
    nearest = nodes[np.argmin(np.linalg.norm(X[nodes] - np.asarray(point, float), axis=1))]
    at = faces[(faces == nearest).any(axis=1)]
    area = 0.5 * np.linalg.norm(np.cross(X[at[:, 1]] - X[at[:, 0]], X[at[:, 2]] - X[at[:, 0]]), axis=1)
    return float(np.sqrt(2.0 * area.mean()))


def contact_cells_across(mesh, point, radius: float, depth: float) -> float:
    """Surface cells across the Hertz contact patch, 2 sqrt(R d) / h, of a tool of `radius` R [m]
    pressed `depth` d [m] into the surface at `point` [m] (h: `surface_cell_size` there)."""
    return 2.0 * np.sqrt(radius * max(depth, 0.0)) / surface_cell_size(mesh, point)


def beam_cells_across(mesh) -> int:
    """Lattice cells across a beam's thinner side (y or z): distinct node coordinates less one."""
    X = mesh.vertices
    return int(min(np.unique(np.round(X[:, axis], 12)).size for axis in (1, 2)) - 1)


def accuracy_warnings(scene, contact_point=None, tool_radius: float | None = None, depth: float | None = None) -> list[str]:
    """What keeps a run of `scene` from being accurate (empty: nothing found).

    contact_point, tool_radius, depth: a tool pressed `depth` [m] into the surface at
    `contact_point` [m] (the indentation set-up); the contact check runs only with them.
    """
    warnings = []
    if contact_point is not None and tool_radius is not None and depth:
        cells = contact_cells_across(scene.mesh, contact_point, tool_radius, depth)
        if cells < MIN_CONTACT_CELLS:
            patch = 2.0 * np.sqrt(tool_radius * depth)
            h = surface_cell_size(scene.mesh, contact_point)
            warnings.append(
                f"the contact patch ({1e3 * patch:.2g} mm across) spans {cells:.1f} surface cells of {1e3 * h:.2g} mm, "
                f"fewer than {MIN_CONTACT_CELLS:g}: the contact force cannot be accurate; use a higher --resolution, "
                f"a larger tool or a deeper indent")
    if "tip_deflection" in scene.metrics:
        split = scene.mesh_spec.get("split", "kuhn")
        cells = beam_cells_across(scene.mesh)
        if cells < MIN_BENDING_CELLS[split]:
            warnings.append(
                f"bending on linear tets ({split} split) with {cells} cells across the beam, fewer than "
                f"{MIN_BENDING_CELLS[split]}: the beam locks and its tip deflects more than 10 % too little; "
                f"use a higher --resolution")
    return warnings
