"""The indentation set-up: a rigid tool pressed into the middle of a scene's top face, the Hertz
force it should meet, the press-hold-release schedule of a plastic dent, and the dent's depth."""

from __future__ import annotations

import numpy as np

from gfem_sim.fem.contact import Tool

__all__ = ["contact_point", "dent_depth", "hertz_force", "indent_schedule", "indentation_tool"]


def contact_point(scene) -> np.ndarray:
    """Where the indentation tool first touches [m]: the middle of the scene's top face."""
    lo, hi = scene.mesh.bounds
    centre = 0.5 * (lo + hi)
    return np.array([centre[0], centre[1], hi[2]])


def indentation_tool(scene, shape: str, radius: float, depth: float):
    """A tool above the middle of the scene's top face, `depth` [m] into it (tip below the
    surface), and its velocity (zero): the Hertz indentation set-up."""
    x0, y0, top = contact_point(scene)
    X, edges = scene.mesh.vertices, scene.mesh.edges
    # Penalty stiffness and smoothing from the element size where the tool touches (the block is
    # graded): kappa = 100 E / h keeps the penetration about 1 % of the local strain over h.
    mid = 0.5 * (X[edges[:, 0]] + X[edges[:, 1]])
    near = np.linalg.norm(mid - np.array([x0, y0, top]), axis=1) < 2.0 * radius
    lengths = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1)
    h = float(np.median(lengths[near])) if near.any() else float(lengths.mean())
    kappa = 100.0 * scene.material.youngs_modulus / h
    # A capsule or blade lies along y (tool x axis turned 90 degrees about z).
    q = [0.0, 0.0, 0.0, 1.0] if shape == "sphere" else [0.0, 0.0, 0.7071067811865476, 0.7071067811865476]
    return Tool(shape, radius, 0.0 if shape == "sphere" else radius * 2, kappa, smoothing=0.05 * h,
                position=np.array([x0, y0, top + radius - depth]), orientation=np.array(q), friction=scene.material.friction)


def hertz_force(scene, radius: float, depth: float) -> float:
    """F = 4/3 E* sqrt(R) d^(3/2) [N], E* = E / (1 - nu^2) (rigid sphere on an elastic half-space)."""
    e_star = scene.material.youngs_modulus / (1.0 - scene.material.poisson_ratio ** 2)
    return 4.0 / 3.0 * e_star * np.sqrt(radius) * max(depth, 0.0) ** 1.5


def indent_schedule(fraction: float, indent: float, radius: float, plastic: bool) -> float:
    """Depth [m] of the tool tip below the rest surface at `fraction` of the run (< 0: above).

    Elastic: a steady descent to `indent`. Plastic: in over the first 40 %, held to 50 %, out to a
    radius above the surface by 70 %, then the body settles with the tool clear of it."""
    if not plastic:
        return fraction * indent
    if fraction <= 0.4:
        return indent * fraction / 0.4
    if fraction <= 0.5:
        return indent
    if fraction <= 0.7:
        return indent - (indent + radius) * (fraction - 0.5) / 0.2
    return -radius


def dent_depth(scene, indenter, positions) -> float:
    """How far [m] the surface point under the tool's axis sits below its rest height: the node
    of the rest surface closest to the axis, among the highest ones (the top the tool meets)."""
    X = scene.mesh.vertices
    axis = indenter.position[:2]
    radial = np.linalg.norm(X[:, :2] - axis, axis=1)
    top = X[:, 2] >= X[:, 2].max() - 0.5 * indenter.radius  # the cap the tool presses
    i = np.flatnonzero(top)[np.argmin(radial[top] + 1e-9 * (X[top, 2].max() - X[top, 2]))]
    return float(X[i, 2] - positions[i, 2])
