"""Graph-based FEM fracture and cutting on the fine mesh (paper sec. 3.1, Algorithm 1).

Every step, before assembly, `FractureModel.apply`:
  1. computes each tet's Cauchy stress sigma = P F^T / J at the start-of-step positions,
  2. projects it on every mesh edge, sigma_e = d^T sigma d with d the edge's current unit direction
     (eq. 1 is this quadratic form written out in direction cosines), averaged over the tets
     within R_d of the edge (the incident tets when R_d = 0; a linear hat kernel otherwise), and
  3. damages every edge with sigma_e above the material's tensile strength. Damage never heals;
     the damaged tets then use the edge-strain energy psi* of `edge_energy` (zeta, eq. 2).

Why Cauchy stress: a tensile strength is measured as force per current area, and sigma is
symmetric and frame-indifferent, so d^T sigma d is the true normal stress on the plane normal to
the edge. (The first Piola-Kirchhoff stress the paper names is not symmetric; for small strains
all measures agree.) Inverted tets contribute no stress (they are compressed).

The pass is two launches over fixed arrays (tets, then edges): its cost does not depend on how
many edges are already broken, and the mesh is never remeshed.

Cutting (`cut_polyline`, `cut_swept_segment`) damages every edge crossed by a swept surface, at
once, recording where along the edge it was crossed (for the visual surface).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
from scipy.spatial import cKDTree
import warp as wp

from gfem_sim.errors import GfemError
from gfem_sim.fem.elasticity import element_stress

__all__ = ["FractureModel", "cut_polyline", "cut_swept_segment", "swept_polyline_triangles"]


@wp.kernel
def damage_edges(
    edge_nodes: wp.array(dtype=wp.vec2i),
    x: wp.array(dtype=wp.vec3d),
    offsets: wp.array(dtype=wp.int32),
    tets: wp.array(dtype=wp.int32),
    weights: wp.array(dtype=wp.float64),
    stress: wp.array(dtype=wp.mat33d),
    strength: wp.float64,
    damage: wp.array(dtype=wp.int32),
    edge_stress: wp.array(dtype=wp.float64),
    new_damage: wp.array(dtype=wp.int32),
):
    e = wp.tid()
    n = edge_nodes[e]
    d = wp.normalize(x[n[1]] - x[n[0]])
    acc = wp.float64(0.0)
    for k in range(offsets[e], offsets[e + 1]):
        acc = acc + weights[k] * wp.dot(d, stress[tets[k]] * d)
    edge_stress[e] = acc
    if damage[e] == 0 and acc > strength:
        damage[e] = 1
        wp.atomic_add(new_damage, 0, 1)


def _averaging(mesh, radius: float):
    """CSR (edge -> tets, weights): the tets whose stress is averaged onto each edge."""
    E = mesh.edges.shape[0]
    m = mesh.tet_count
    edge_ids = mesh.tet_edges.ravel()
    tet_ids = np.repeat(np.arange(m), 6)
    incident = sps.coo_matrix((np.ones(edge_ids.shape[0]), (edge_ids, tet_ids)), shape=(E, m)).tocsr()
    W = incident
    if radius > 0.0:
        X = mesh.vertices
        mid = 0.5 * (X[mesh.edges[:, 0]] + X[mesh.edges[:, 1]])
        centroid = X[mesh.tets].mean(axis=1)
        pairs = cKDTree(mid).sparse_distance_matrix(cKDTree(centroid), radius, output_type="coo_matrix")
        hat = sps.coo_matrix((1.0 - pairs.data / radius, (pairs.row, pairs.col)), shape=(E, m)).tocsr()
        # Incident tets always take part, even when their centroid lies beyond R_d.
        W = hat.maximum(incident * 1e-3)
    W = sps.csr_matrix(W)
    row_sum = np.asarray(W.sum(axis=1)).ravel()
    W = sps.csr_matrix(sps.diags(1.0 / row_sum) @ W)
    W.sort_indices()
    return W.indptr.astype(np.int32), W.indices.astype(np.int32), W.data.astype(np.float64)


class FractureModel:
    """Device data of the stress-driven fracture pass for one model.

    tensile_strength: [Pa] an edge breaks when its normal stress exceeds it.
    radius: R_d [m], support of the stress averaging kernel (0: incident tets only); larger
        values give more diffuse cracks.
    """

    def __init__(self, model, tensile_strength: float, radius: float = 0.0):
        if not tensile_strength > 0.0:
            raise GfemError(f"tensile_strength is {tensile_strength} Pa; it must be > 0")
        if radius < 0.0:
            raise GfemError(f"fracture radius is {radius} m; it must be >= 0")
        self.model = model
        self.tensile_strength = float(tensile_strength)
        self.radius = float(radius)
        offsets, tets, weights = _averaging(model.mesh, radius)
        dev = model.device
        self.offsets = wp.array(offsets, dtype=wp.int32, device=dev)
        self.tets = wp.array(tets, dtype=wp.int32, device=dev)
        self.weights = wp.array(weights, dtype=wp.float64, device=dev)
        self.stress = wp.zeros(model.tet_count, dtype=wp.mat33d, device=dev)
        """Cauchy stress of each tet at the last pass [Pa], shape (tet_count,), mat33d."""
        self.edge_stress = wp.zeros(model.edge_count, dtype=wp.float64, device=dev)
        """Averaged normal stress of each edge at the last pass [Pa], shape (edge_count,)."""
        self.new_damage = wp.zeros(1, dtype=wp.int32, device=dev)
        """Edges broken by stress since creation (cumulative), shape (1,), int32."""

    def apply(self, positions: wp.array, damage: wp.array, dm_inv: wp.array | None = None) -> None:
        """Break the edges whose stress at `positions` exceeds the strength (updates `damage`);
        dm_inv: the rest shape the elements see (a plastic state's; default the model's)."""
        model = self.model
        wp.launch(
            element_stress,
            dim=model.tet_count,
            inputs=[positions, model.tets, model.dm_inv if dm_inv is None else dm_inv, model.mu, model.lam, model.material.model_id,
                    model.tet_edges, damage, model.edge_inv_len2, model.edge_stiffness],
            outputs=[self.stress],
            device=model.device,
        )
        wp.launch(
            damage_edges,
            dim=model.edge_count,
            inputs=[model.edge_nodes, positions, self.offsets, self.tets, self.weights, self.stress, self.tensile_strength],
            outputs=[damage, self.edge_stress, self.new_damage],
            device=model.device,
        )


# -- cutting -----------------------------------------------------------------------------------


@wp.kernel
def cut_edges(
    edge_nodes: wp.array(dtype=wp.vec2i),
    x: wp.array(dtype=wp.vec3d),
    triangles: wp.array(dtype=wp.mat33d),
    damage: wp.array(dtype=wp.int32),
    cut_parameter: wp.array(dtype=wp.float64),
    count: wp.array(dtype=wp.int32),
):
    """Damage edge e if its segment crosses any triangle (rows = corners) of the cut surface."""
    e = wp.tid()
    n = edge_nodes[e]
    p = x[n[0]]
    q = x[n[1]]
    d = q - p
    eps = wp.float64(1.0e-12)
    for k in range(triangles.shape[0]):
        tri = triangles[k]
        v0 = tri[0]
        e1 = tri[1] - v0
        e2 = tri[2] - v0
        h = wp.cross(d, e2)
        a = wp.dot(e1, h)
        if wp.abs(a) > eps * wp.length(e1) * wp.length(e2) * wp.length(d):
            f = wp.float64(1.0) / a
            s = p - v0
            u = f * wp.dot(s, h)
            qv = wp.cross(s, e1)
            v = f * wp.dot(d, qv)
            t = f * wp.dot(e2, qv)
            if u >= wp.float64(0.0) and v >= wp.float64(0.0) and u + v <= wp.float64(1.0) and t >= wp.float64(0.0) and t <= wp.float64(1.0):
                if damage[e] == 0:
                    damage[e] = 1
                    cut_parameter[e] = t
                    wp.atomic_add(count, 0, 1)


def swept_polyline_triangles(polyline, direction, depth: float) -> np.ndarray:
    """Triangles (k, 3, 3) [m] of the surface swept by a polyline moved `depth` along `direction`."""
    pts = np.asarray(polyline, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise GfemError(f"cut polyline must have at least 2 points of 3 coordinates, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise GfemError("cut polyline has non-finite points")
    norm = np.linalg.norm(d)
    if d.shape != (3,) or not np.isfinite(norm) or norm == 0.0:
        raise GfemError(f"cut direction must be a finite non-zero 3-vector, got {d.tolist()}")
    if not depth > 0.0:
        raise GfemError(f"cut depth is {depth} m; it must be > 0")
    off = (depth / norm) * d
    a, b = pts[:-1], pts[1:]
    return np.concatenate([np.stack([a, b, b + off], axis=1), np.stack([a, b + off, a + off], axis=1)])


def _cut(model, state, triangles: np.ndarray) -> int:
    if triangles.shape[0] == 0:
        return 0
    dev = model.device
    count = wp.zeros(1, dtype=wp.int32, device=dev)
    wp.launch(
        cut_edges,
        dim=model.edge_count,
        inputs=[model.edge_nodes, state.positions, wp.array(triangles, dtype=wp.mat33d, device=dev)],
        outputs=[state.damage, state.cut_parameter, count],
        device=dev,
    )
    state.damage_version += 1
    return int(count.numpy()[0])


def cut_polyline(model, state, polyline, direction, depth: float) -> int:
    """Cut with the surface swept by `polyline` (k, 3) [m] over `depth` [m] along `direction`.

    Every edge of the current (deformed) mesh that crosses the surface is damaged at once.
    Returns the number of newly damaged edges.
    """
    return _cut(model, state, swept_polyline_triangles(polyline, direction, depth))


def cut_swept_segment(model, state, a0, b0, a1, b1) -> int:
    """Cut with a blade: the segment a0-b0 (blade edge at one pose) swept to a1-b1 (the next pose)."""
    quad = np.asarray([a0, b0, b1, a1], dtype=np.float64)
    if quad.shape != (4, 3) or not np.all(np.isfinite(quad)):
        raise GfemError("blade sweep needs four finite 3D points a0, b0, a1, b1")
    return _cut(model, state, np.stack([quad[[0, 1, 2]], quad[[0, 2, 3]]]))
