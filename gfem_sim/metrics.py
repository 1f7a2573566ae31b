"""Scene metrics and their analytic references."""

from __future__ import annotations

import numpy as np

__all__ = ["euler_bernoulli_tip_deflection", "scene_metrics", "tip_deflection", "volume", "volume_change"]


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
    return float(-(positions[tip, axis] - mesh.vertices[tip, axis]).mean())


def euler_bernoulli_tip_deflection(length, width, height, youngs_modulus, density, g) -> float:
    """Tip deflection [m] of a cantilever under its weight: q L^4 / (8 E I), q = rho g A, I = w h^3 / 12."""
    q = density * g * width * height
    inertia = width * height**3 / 12.0
    return q * length**4 / (8.0 * youngs_modulus * inertia)


def scene_metrics(scene, positions: np.ndarray) -> dict:
    """The metrics a scene declares, evaluated at `positions`."""
    out = {}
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
