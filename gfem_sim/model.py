"""Model: the time-invariant description of a simulated body, on the Warp device.

Built once from a `TetMesh`, a `Material`, the Dirichlet nodes and gravity. It holds the rest
geometry (shape-function gradients, volumes, lumped masses), the per-tet material parameters and
the block-sparse pattern of the system matrix with, for each tet, where its 16 3x3 blocks go, so
that assembly every step is a scatter into fixed slots (no topology work on the hot path).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sps
import warp as wp
import warp.sparse as wps

from gfem_sim.errors import SceneError
from gfem_sim.fem.contact import contact_areas
from gfem_sim.fem.edge_energy import edge_stiffness_matrices, mat66d, vec6d
from gfem_sim.fem.fracture import FractureModel
from gfem_sim.fem.material import lame_parameters, Material
from gfem_sim.fem.plasticity import Plasticity
from gfem_sim.mesh.tetmesh import TetMesh

__all__ = ["Model", "SparsityPattern", "build_model"]


@dataclass
class SparsityPattern:
    """Block-CSR pattern of node-node couplings (diagonal + mesh edges), host side.

    offsets: (n+1,) int32 row starts; columns: (nnz,) int32; rows: (nnz,) int32 row of each block.
    tet_block_index: (m, 16) int32 slot of block (a, b) of tet e at [e, 4a + b].
    diag_index: (n,) int32 slot of each diagonal block.
    """

    offsets: np.ndarray
    columns: np.ndarray
    rows: np.ndarray
    tet_block_index: np.ndarray
    diag_index: np.ndarray

    @property
    def nnz(self) -> int:
        return int(self.columns.shape[0])

    def block_slots(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Slot of each (row, col) block; every pair must be in the pattern."""
        lookup = sps.csr_matrix(
            (np.arange(1, self.nnz + 1, dtype=np.int64), self.columns, self.offsets),
            shape=(self.offsets.shape[0] - 1,) * 2,
        )
        slots = np.asarray(lookup[rows, cols]).ravel() - 1
        assert np.all(slots >= 0), "block outside the sparsity pattern"
        return slots.astype(np.int32)


@dataclass
class Model:
    """Rest geometry, material and constraints of one body on one Warp device."""

    mesh: TetMesh
    material: Material
    device: wp.context.Device
    gravity: np.ndarray
    """Gravitational acceleration [m/s^2], shape (3,)."""
    constrained: np.ndarray
    """Dirichlet components, shape (node_count, 3), bool (host copy of `fixed`)."""
    fixed_mask: np.ndarray
    """Nodes held in all three components, shape (node_count,), bool (they belong to no handle)."""
    pattern: SparsityPattern
    mass_host: np.ndarray
    """Lumped nodal masses [kg], shape (node_count,) (host copy of `mass`)."""

    rest_positions: wp.array = field(repr=False)
    """Rest positions [m], shape (node_count,), vec3d."""
    tets: wp.array = field(repr=False)
    """Vertex indices, shape (tet_count,), vec4i."""
    dm_inv: wp.array = field(repr=False)
    """Inverse rest edge matrix [1/m], shape (tet_count,), mat33d."""
    rest_volume: wp.array = field(repr=False)
    """Rest volumes [m^3], shape (tet_count,), float64."""
    mass: wp.array = field(repr=False)
    """Lumped nodal masses [kg], shape (node_count,), float64."""
    mu: wp.array = field(repr=False)
    """First kernel Lame parameter per tet [Pa], shape (tet_count,), float64."""
    lam: wp.array = field(repr=False)
    """Second kernel Lame parameter per tet [Pa], shape (tet_count,), float64."""
    fixed: wp.array = field(repr=False)
    """Dirichlet bits of each node (1: x, 2: y, 4: z prescribed), shape (node_count,), int32."""
    tet_block_index: wp.array = field(repr=False)
    """Block slots of each tet, shape (tet_count, 16), int32."""
    diag_index: wp.array = field(repr=False)
    """Diagonal block slot of each node, shape (node_count,), int32."""
    tet_edges: wp.array = field(repr=False)
    """Mesh edge index of each tet's 6 edges (mesh.TET_EDGE_PAIRS order), shape (tet_count, 6), int32."""
    edge_nodes: wp.array = field(repr=False)
    """End nodes of each mesh edge, shape (edge_count,), vec2i."""
    edge_inv_len2: wp.array = field(repr=False)
    """1 / rest length^2 of each tet's edges [1/m^2], shape (tet_count,), vec6d (edge_energy)."""
    edge_stiffness: wp.array = field(repr=False)
    """Edge-strain stiffness C of each tet [Pa], shape (tet_count,), mat66d (edge_energy)."""
    contact_area: wp.array = field(repr=False, default=None)
    """Surface share A_i of each node for the contact penalty [m^2], shape (node_count,)."""
    fracture: object = None
    """FractureModel when the material has a tensile strength (stress-driven fracture), else None."""
    plasticity: object = None
    """Plasticity (flow parameters) when the material has a yield strain, else None; the plastic
    state itself is part of each State."""

    @property
    def can_break(self) -> bool:
        """Whether a step can damage edges by itself (stress or ductile fracture), not only cuts."""
        return self.fracture is not None or (self.plasticity is not None and self.plasticity.can_break)

    @property
    def size(self) -> float:
        """Largest extent of the rest bounding box [m]."""
        lo, hi = self.mesh.bounds
        return float(np.max(hi - lo))

    @property
    def node_count(self) -> int:
        return self.mesh.node_count

    @property
    def tet_count(self) -> int:
        return self.mesh.tet_count

    @property
    def edge_count(self) -> int:
        return int(self.mesh.edges.shape[0])

    def new_system_matrix(self) -> wps.BsrMatrix:
        """A zero matrix with this model's block pattern (3x3 float64 blocks)."""
        A = wps.bsr_zeros(self.node_count, self.node_count, wp.mat33d, device=self.device)
        rows = wp.array(self.pattern.rows, dtype=wp.int32, device=self.device)
        cols = wp.array(self.pattern.columns, dtype=wp.int32, device=self.device)
        wps.bsr_set_from_triplets(A, rows, cols, values=None, prune_numerical_zeros=False)
        # Warp stores the pattern it was given row-major with sorted columns, as ours is.
        assert np.array_equal(A.offsets.numpy()[: self.node_count + 1], self.pattern.offsets)
        assert np.array_equal(A.columns.numpy()[: self.pattern.nnz], self.pattern.columns)
        return A


def _sparsity_pattern(mesh: TetMesh) -> SparsityPattern:
    n = mesh.node_count
    edges = mesh.edges
    rows = np.concatenate([np.arange(n), edges[:, 0], edges[:, 1]])
    cols = np.concatenate([np.arange(n), edges[:, 1], edges[:, 0]])
    csr = sps.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(n, n))
    csr.sort_indices()
    offsets = csr.indptr.astype(np.int32)
    columns = csr.indices.astype(np.int32)
    block_rows = np.repeat(np.arange(n, dtype=np.int32), np.diff(offsets))
    pattern = SparsityPattern(offsets, columns, block_rows, np.zeros((0, 16), np.int32), np.zeros(0, np.int32))
    t = mesh.tets
    a = np.repeat(np.arange(4), 4)
    b = np.tile(np.arange(4), 4)
    pattern.tet_block_index = pattern.block_slots(t[:, a].ravel(), t[:, b].ravel()).reshape(-1, 16)
    pattern.diag_index = pattern.block_slots(np.arange(n), np.arange(n))
    return pattern


def build_model(
    mesh: TetMesh,
    material: Material,
    fixed_mask: np.ndarray | None = None,
    gravity=(0.0, 0.0, -9.81),
    device=None,
    fracture_radius: float = 0.0,
) -> Model:
    """Move a mesh and its material onto `device` and precompute everything static.

    fixed_mask: the Dirichlet constraints: (node_count,) bool for nodes held in all components, or
        (node_count, 3) bool per component (None: none).
    gravity: [m/s^2].
    fracture_radius: R_d [m] of the stress averaging when the material can fracture.
    """
    device = wp.get_device(device)
    n, m = mesh.node_count, mesh.tet_count
    constrained = np.zeros((n, 3), bool) if fixed_mask is None else np.asarray(fixed_mask, bool)
    if constrained.shape == (n,):
        constrained = np.repeat(constrained[:, None], 3, axis=1)
    if constrained.shape != (n, 3):
        raise SceneError(f"fixed nodes: mask has shape {constrained.shape}, expected ({n},) or ({n}, 3)")
    fixed_mask = constrained.all(axis=1)
    gravity = np.asarray(gravity, np.float64)
    if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
        raise SceneError(f"gravity must be 3 finite numbers [m/s^2], got {gravity.tolist()}")

    X = mesh.vertices
    t = mesh.tets
    dm = np.stack([X[t[:, 1]] - X[t[:, 0]], X[t[:, 2]] - X[t[:, 0]], X[t[:, 3]] - X[t[:, 0]]], axis=2)
    volume = np.linalg.det(dm) / 6.0
    mass = np.zeros(n)
    np.add.at(mass, t.ravel(), np.repeat(material.density * volume / 4.0, 4))
    mu, lam = material.kernel_parameters()
    pattern = _sparsity_pattern(mesh)
    # The damaged-tet energy (edge_energy) is StVK written in edge strains: linear Lame parameters.
    inv_len2, edge_C = edge_stiffness_matrices(X, t, *lame_parameters(material.youngs_modulus, material.poisson_ratio))

    def arr(values, dtype):
        return wp.array(values, dtype=dtype, device=device)

    model = Model(
        mesh=mesh,
        material=material,
        device=device,
        gravity=gravity,
        constrained=constrained,
        fixed_mask=fixed_mask,
        pattern=pattern,
        mass_host=mass,
        rest_positions=arr(X, wp.vec3d),
        tets=arr(t.astype(np.int32), wp.vec4i),
        dm_inv=arr(np.linalg.inv(dm), wp.mat33d),
        rest_volume=arr(volume, wp.float64),
        mass=arr(mass, wp.float64),
        mu=arr(np.full(m, mu), wp.float64),
        lam=arr(np.full(m, lam), wp.float64),
        fixed=arr((constrained * np.array([1, 2, 4])).sum(axis=1).astype(np.int32), wp.int32),
        tet_block_index=arr(pattern.tet_block_index, wp.int32),
        diag_index=arr(pattern.diag_index, wp.int32),
        tet_edges=arr(mesh.tet_edges.astype(np.int32), wp.int32),
        edge_nodes=arr(mesh.edges.astype(np.int32), wp.vec2i),
        edge_inv_len2=arr(inv_len2, vec6d),
        edge_stiffness=arr(edge_C, mat66d),
    )
    model.contact_area = arr(contact_areas(mesh), wp.float64)
    if material.tensile_strength is not None:
        model.fracture = FractureModel(model, material.tensile_strength, fracture_radius)
    if material.yield_strain is not None:
        model.plasticity = Plasticity(model, material.yield_strain, material.hardening, material.fracture_strain)
    return model

