"""Scene metrics and their analytic references."""

from __future__ import annotations

import numpy as np

__all__ = ["euler_bernoulli_tip_deflection", "pieces", "probe_values", "scene_metrics", "tip_deflection", "volume", "volume_change"]


def volume(tets: np.ndarray, positions: np.ndarray) -> float:
    """Total signed volume [m^3] of a tet mesh at `positions` (n, 3)."""
    x = positions[tets]
    d = x[:, 1:] - x[:, :1]
    return float(np.einsum("ij,ij->i", d[:, 0], np.cross(d[:, 1], d[:, 2])).sum() / 6.0)


def volume_change(mesh, positions: np.ndarray) -> float:
    """(V - V0) / V0, signed."""
    v0 = volume(mesh.tets, mesh.vertices)
    return (volume(mesh.tets, positions) - v0) / v0


def tip_deflection(mesh, positions: np.ndarray, axis: int = 2) -> float:
    """Downward displacement [m] of the free end (x = max) of a beam, averaged over its face."""
    x = mesh.vertices[:, 0]
    tip = x >= x.max() - 1e-9 * max(x.max() - x.min(), 1e-300)
    return float((mesh.vertices[tip, axis] - positions[tip, axis]).mean())  # rest - deformed: +0.0 at rest, not -0.0


def euler_bernoulli_tip_deflection(length, width, height, youngs_modulus, density, g) -> float:
    """Tip deflection [m] of a cantilever under its weight: q L^4 / (8 E I), q = rho g A, I = w h^3 / 12."""
    q = density * g * width * height
    inertia = width * height**3 / 12.0
    return q * length**4 / (8.0 * youngs_modulus * inertia)


def scene_metrics(scene, positions: np.ndarray, damage: np.ndarray | None = None) -> dict:
    """The metrics a scene declares, evaluated at `positions` (and `damage`, per mesh edge)."""
    out = {}
    if damage is not None and ("pieces" in scene.metrics or scene.material.tensile_strength is not None):
        out["pieces"], out["debris_nodes"] = pieces(scene.mesh, damage)
        out["damaged_edges"] = int(np.count_nonzero(damage))
    if "tip_deflection" in scene.metrics:
        spec = scene.mesh_spec
        out["tip_deflection_m"] = tip_deflection(scene.mesh, positions)
        out["analytic_tip_deflection_m"] = euler_bernoulli_tip_deflection(
            spec["length"], spec["width"], spec["height"], scene.material.youngs_modulus,
            scene.material.density, float(np.abs(scene.gravity[2])),
        )
    if "volume_change" in scene.metrics:
        out["volume_change"] = volume_change(scene.mesh, positions)
    return out


def pieces(mesh, damage: np.ndarray) -> tuple[int, int]:
    """(pieces, debris nodes) of a fractured body.

    A piece is a connected component of nodes over intact edges that still holds at least one
    fully intact tet (so it has volume and stiffness); components without one (a few nodes left
    hanging on a broken edge, or single loose nodes) are debris, counted by their nodes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    damage = np.asarray(damage) != 0
    intact = mesh.edges[~damage]
    n = mesh.node_count
    graph = coo_matrix((np.ones(intact.shape[0]), (intact[:, 0], intact[:, 1])), shape=(n, n))
    count, label = connected_components(graph, directed=False)
    solid = ~damage[mesh.tet_edges].any(axis=1)
    has_solid = np.zeros(count, bool)
    has_solid[label[mesh.tets[solid, 0]]] = True
    return int(has_solid.sum()), int(np.sum(~has_solid[label]))


def probe_values(scene, positions: np.ndarray, reaction: np.ndarray) -> dict:
    """The scene's probes: `force` sums the reaction force [N] on a node set along an axis,
    `distance` is mean(b) - mean(a) along an axis minus its rest value [m]."""
    out = {}
    for name, p in scene.probes.items():
        axis = p["axis"]
        if p["kind"] == "force":
            out[f"{name}_n"] = float(reaction[p["nodes"], axis].sum())
        else:
            rest = scene.mesh.vertices
            now = positions[p["b"], axis].mean() - positions[p["a"], axis].mean()
            out[f"{name}_m"] = float(now - (rest[p["b"], axis].mean() - rest[p["a"], axis].mean()))
    return out
