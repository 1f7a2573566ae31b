"""Anchors and the grab brush: nodes held by stiff springs to targets, inside the implicit step.

An anchor pins the nodes inside a sphere where they are (the paper's anchoring tools; tissue
pinning in surgery); moving it drags them along (retraction). The brush is the tool in "brush"
mode: when it touches the surface, the nodes near it are grabbed, with a weight falling off with
their distance from the tool's surface, and follow the tool's rigid motion (a sculptor's grab).

Both are zero-rest-length springs E_k = k_k/2 |x_i - t_k|^2, added to the Newton system like the
contact penalty (gradient into f_int, k I into the node's diagonal block), not Dirichlet
conditions: the Galerkin hierarchy leaves Dirichlet nodes out of its handles, so pinning by
constraint at run time would mean rebuilding it; a spring changes only the diagonal, which the
coarse operators U^T A U pick up the same step. The price is a tracking error f / k: with
k = factor E h_i (h_i the node's lumped volume to the 1/3, E Young's modulus, factor 100 by
default) a pinned node lags its target by about 1 % of the elastic displacement of an element
around it, and the springs are stiff enough to dominate their rows (fast Jacobi smoothing) but
far from the contact penalty's stiffness.

`Attachments` is the host-side book: it owns the anchors and the grab and writes the compact
(node, target, stiffness) list into a `Control` before each step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from gfem_sim.errors import GfemError
from gfem_sim.fem.elasticity import free_projection

__all__ = ["Springs", "Anchor", "Attachments", "Grab", "accumulate_attachments", "checked_sphere"]


def checked_sphere(center, radius) -> tuple[np.ndarray, float]:
    """An anchor's centre [m] (3,) and radius [m], or GfemError saying what is wrong."""
    center = np.asarray(center, float)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise GfemError(f"anchor centre must be 3 finite numbers, got {center.tolist()}")
    if not (np.isfinite(radius) and radius > 0):
        raise GfemError(f"anchor radius is {radius}; it must be a positive length [m]")
    return center, float(radius)


@wp.kernel
def accumulate_attachments(
    x: wp.array(dtype=wp.vec3d),
    node: wp.array(dtype=wp.int32),
    target: wp.array(dtype=wp.vec3d),
    stiffness: wp.array(dtype=wp.float64),
    count: wp.array(dtype=wp.int32),
    fixed: wp.array(dtype=wp.int32),
    diag_index: wp.array(dtype=wp.int32),
    hessian_scale: wp.float64,
    energy: wp.array(dtype=wp.float64),
    f_int: wp.array(dtype=wp.vec3d),
    blocks: wp.array(dtype=wp.mat33d),
):
    """Spring k of entry j (< count[0]) between node[j] and target[j]: energy, gradient into
    f_int and hessian_scale * P k I P into the node's diagonal block (empty `blocks`: skipped)."""
    j = wp.tid()
    if j >= count[0]:
        return
    i = node[j]
    if fixed[i] == 7:
        return
    k = stiffness[j]
    d = x[i] - target[j]
    wp.atomic_add(energy, 0, wp.float64(0.5) * k * wp.dot(d, d))
    wp.atomic_add(f_int, i, k * d)
    if blocks.shape[0] > 0:
        P = free_projection(fixed[i])
        wp.atomic_add(blocks, diag_index[i], (hessian_scale * k) * P)


@dataclass(frozen=True)
class Springs:
    """Zero-rest-length springs: `nodes` (k,) int32 held to `targets` (k, 3) [m] with `stiffness`
    (k,) [N/m]."""

    nodes: np.ndarray
    targets: np.ndarray
    stiffness: np.ndarray

    @classmethod
    def empty(cls) -> "Springs":
        return cls(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0))


@dataclass
class Anchor:
    """Nodes pinned to targets: `targets` [m] (k, 3) are where `nodes` were when pinned, moved
    rigidly with the anchor's centre since."""

    nodes: np.ndarray
    targets: np.ndarray
    center: np.ndarray
    radius: float


@dataclass
class Grab:
    """Nodes the brush holds: offsets [m] (k, 3) in the tool's frame at the grab, and weights."""

    nodes: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray


class Attachments:
    """Anchors (by id) and the brush's grab of one model, and the springs they put in a Control.

    stiffness_factor: k_i = factor E h_i [N/m] (see the module docstring).
    """

    def __init__(self, model, stiffness_factor: float = 100.0):
        if not (np.isfinite(stiffness_factor) and stiffness_factor > 0):
            raise GfemError(f"anchor stiffness factor is {stiffness_factor}; it must be > 0")
        mesh = model.mesh
        volume = np.zeros(mesh.node_count)
        np.add.at(volume, mesh.tets.ravel(), np.repeat(mesh.volumes / 4.0, 4))
        self.node_stiffness = stiffness_factor * model.material.youngs_modulus * np.cbrt(volume)
        self.free = ~model.fixed_mask
        self.anchors: dict[int, Anchor] = {}
        self.grab: Grab | None = None
        self.version = 0
        """Bumped by every change of the anchors or the grab (a static set needs no new upload)."""

    # -- anchors ---------------------------------------------------------------------------------
    def pin(self, anchor_id: int, center, radius: float, positions: np.ndarray) -> int:
        """Pin the free nodes within `radius` [m] of `center` [m] where they are now (replacing an
        anchor of the same id); returns how many. GfemError when the sphere holds no node."""
        center, radius = checked_sphere(center, radius)
        inside = np.flatnonzero((np.linalg.norm(positions - center, axis=1) <= radius) & self.free)
        if not inside.size:
            raise GfemError(f"anchor {anchor_id}: no free node within {radius} m of {center.tolist()}")
        self.anchors[int(anchor_id)] = Anchor(inside, positions[inside].copy(), center, radius)
        self.version += 1
        return int(inside.size)

    def move(self, anchor_id: int, center) -> None:
        """Move anchor `anchor_id` so its centre is at `center` [m]: its nodes follow (retraction)."""
        anchor = self.anchors.get(int(anchor_id))
        if anchor is None:
            raise GfemError(f"no anchor {anchor_id} to move (anchors: {sorted(self.anchors)})")
        center = np.asarray(center, float)
        anchor.targets = anchor.targets + (center - anchor.center)
        anchor.center = center
        self.version += 1

    def release(self, anchor_id: int | None = None) -> int:
        """Release one anchor (None: all); returns how many anchors were released."""
        if anchor_id is None:
            count = len(self.anchors)
            self.anchors.clear()
        else:
            count = int(self.anchors.pop(int(anchor_id), None) is not None)
        self.version += count > 0
        return count

    # -- the brush -------------------------------------------------------------------------------
    def start_grab(self, tool, positions: np.ndarray, reach: float) -> int:
        """Grab the free nodes within `reach` [m] of the tool's surface (or inside it), weighted
        (1 - d / reach)^2 with d their distance outside it; returns how many (0: not touching)."""
        R = tool.rotation
        local = (positions - tool.position) @ R  # R^T (x - p), row-wise
        distance = _surface_distance(tool, local)
        near = np.flatnonzero((distance < reach) & self.free)
        if not near.size or not (distance[near] <= 0.0).any():  # grabs only what it touches
            return 0
        weights = (1.0 - np.clip(distance[near], 0.0, None) / reach) ** 2
        self.grab = Grab(near, local[near], weights)
        self.version += 1
        return int(near.size)

    def end_grab(self) -> None:
        self.version += self.grab is not None
        self.grab = None

    # -- into the step ---------------------------------------------------------------------------
    def springs(self, tool=None) -> Springs:
        """The springs of all anchors and the grab (its targets follow `tool`'s pose)."""
        nodes, targets, stiffness = [], [], []
        for anchor in self.anchors.values():
            nodes.append(anchor.nodes)
            targets.append(anchor.targets)
            stiffness.append(self.node_stiffness[anchor.nodes])
        if self.grab is not None and tool is not None:
            grab = self.grab_springs(tool)
            nodes.append(grab.nodes)
            targets.append(grab.targets)
            stiffness.append(grab.stiffness)
        if not nodes:
            return Springs.empty()
        return Springs(np.concatenate(nodes).astype(np.int32), np.concatenate(targets), np.concatenate(stiffness))

    def grab_springs(self, tool) -> Springs:
        """The grab's part of `springs` alone (empty when not grabbing)."""
        if self.grab is None:
            return Springs.empty()
        g = self.grab
        return Springs(g.nodes, tool.position + g.offsets @ tool.rotation.T, g.weights * self.node_stiffness[g.nodes])


def _surface_distance(tool, local: np.ndarray) -> np.ndarray:
    """Signed distance [m] of points given in the tool's frame to its surface (contact.py's shapes)."""
    core = np.zeros_like(local)
    if tool.shape != "sphere":
        core[:, 0] = np.clip(local[:, 0], -tool.half_length, tool.half_length)
    return np.linalg.norm(local - core, axis=1) - tool.radius
