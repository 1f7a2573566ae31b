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
once, recording where along the edge it was crossed (for the visual surface). Whether an edge
crosses is a sign test on its nodes' distances to the surface; a node on the surface (within
`CUT_TOLERANCE` of the body's size) always counts as on the side of the surface's normal, so
the answer does not depend on rounding (`cut_edges`). `find_cut_edges` and `apply_cut_edges`
split a cut into its decision and its effect, so a replay can apply the edges a recorded cut
damaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sps
from scipy.spatial import cKDTree
import warp as wp

from gfem_sim.errors import GfemError
from gfem_sim.fem.elasticity import element_stress

__all__ = ["CUT_TOLERANCE", "CutEdges", "FractureModel", "apply_cut_edges", "cut_polyline", "cut_swept_segment", "cut_tolerance",
           "find_cut_edges", "swept_polyline_triangles"]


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


#: Half-width of the band around a cut surface, as a fraction of the body's size: a node within
#: it lies on the surface and counts as being on the side its normal points to. A node that lies
#: on the surface exactly (a lattice or symmetry plane) is moved off it by rounding, to a side
#: that depends on the CPU; the band gives it the same side on every CPU. Far wider than rounding,
#: far narrower than any element (docs/determinism.md).
CUT_TOLERANCE = 1.0e-9


@wp.kernel
def cut_edges(
    edge_nodes: wp.array(dtype=wp.vec2i),
    x: wp.array(dtype=wp.vec3d),
    triangles: wp.array(dtype=wp.mat33d),
    tol: wp.float64,
    damage: wp.array(dtype=wp.int32),
    cut_parameter: wp.array(dtype=wp.float64),
):
    """Damage intact edge e if it crosses a triangle (rows = corners) of the cut surface: its
    nodes lie on opposite sides of the triangle's plane, a node within `tol` [m] of the plane
    counting as on the side of the normal (v1 - v0) x (v2 - v0), and the crossing point lies in
    the triangle or within `tol` of it. The first triangle crossed sets the cut parameter."""
    e = wp.tid()
    if damage[e] != 0:
        return
    n = edge_nodes[e]
    p = x[n[0]]
    q = x[n[1]]
    for k in range(triangles.shape[0]):
        v0 = triangles[k][0]
        v1 = triangles[k][1]
        v2 = triangles[k][2]
        normal = wp.cross(v1 - v0, v2 - v0)
        if wp.length(normal) > wp.float64(0.0):  # degenerate triangles cut nothing
            normal = wp.normalize(normal)
            sp = wp.dot(p - v0, normal)
            sq = wp.dot(q - v0, normal)
            if (sp > -tol) != (sq > -tol):
                t = wp.clamp(sp / (sp - sq), wp.float64(0.0), wp.float64(1.0))
                c = p + t * (q - p)
                # In-plane distances to the three edge lines, positive inside (the corners run
                # counter-clockwise about the normal).
                d0 = wp.dot(c - v0, wp.normalize(wp.cross(normal, v1 - v0)))
                d1 = wp.dot(c - v1, wp.normalize(wp.cross(normal, v2 - v1)))
                d2 = wp.dot(c - v2, wp.normalize(wp.cross(normal, v0 - v2)))
                if d0 >= -tol and d1 >= -tol and d2 >= -tol:
                    damage[e] = 1
                    cut_parameter[e] = t
                    return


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


def cut_tolerance(model) -> float:
    """The band [m] of `cut_edges` for `model`: CUT_TOLERANCE times its rest size."""
    lo, hi = model.mesh.bounds
    return CUT_TOLERANCE * float(np.max(hi - lo))


@dataclass(frozen=True)
class CutEdges:
    """The edges a cut damages: `edges` (k,) int64 rows of mesh.edges and `parameters` (k,)
    float64 where the cut crosses each, as a fraction from its first node (State.cut_parameter)."""

    edges: np.ndarray
    parameters: np.ndarray


def find_cut_edges(model, state, triangles: np.ndarray) -> CutEdges:
    """The intact edges of `state` (its deformed positions) that the cut surface `triangles`
    (k, 3, 3) [m] crosses; `state` is left unchanged."""
    triangles = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if triangles.shape[0] == 0:
        return CutEdges(np.zeros(0, np.int64), np.zeros(0))
    dev = model.device
    damage, parameter = wp.clone(state.damage), wp.clone(state.cut_parameter)
    wp.launch(
        cut_edges,
        dim=model.edge_count,
        inputs=[model.edge_nodes, state.positions, wp.array(triangles, dtype=wp.mat33d, device=dev), cut_tolerance(model)],
        outputs=[damage, parameter],
        device=dev,
    )
    edges = np.flatnonzero(damage.numpy() != state.damage.numpy())
    return CutEdges(edges, parameter.numpy()[edges])


def apply_cut_edges(model, state, cut: CutEdges) -> int:
    """Damage `cut`'s edges in `state`, each with its cut parameter (an edge already damaged
    keeps its own). Returns the number of newly damaged edges."""
    edges = np.asarray(cut.edges, dtype=np.int64)
    parameters = np.asarray(cut.parameters, dtype=np.float64)
    if edges.ndim != 1 or edges.shape != parameters.shape:
        raise GfemError(f"cut edges {edges.shape} and parameters {parameters.shape} must be two lists of one length")
    if edges.size and not (edges.min() >= 0 and edges.max() < model.edge_count):
        raise GfemError(f"cut edges must be edge ids in [0, {model.edge_count})")
    if not np.all((parameters >= 0.0) & (parameters <= 1.0)):
        raise GfemError("cut parameters must lie in [0, 1]")
    damage = state.damage.numpy().copy()
    fresh = damage[edges] == 0
    if not fresh.any():
        return 0
    parameter = state.cut_parameter.numpy().copy()
    damage[edges[fresh]] = 1
    parameter[edges[fresh]] = parameters[fresh]
    state.damage.assign(damage)
    state.cut_parameter.assign(parameter)
    state.damage_version += 1
    return int(np.unique(edges[fresh]).size)


def _cut(model, state, triangles: np.ndarray) -> int:
    return apply_cut_edges(model, state, find_cut_edges(model, state, triangles))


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
