"""Region selectors (slab, box, sphere): which nodes a `fixed`, `moving` or probe entry means."""

from __future__ import annotations

import numpy as np

from gfem_sim.errors import SceneError
from gfem_sim.scene import fields


AXES = {"x": 0, "y": 1, "z": 2}


def select_nodes(vertices: np.ndarray, selector: dict, where: str = "fixed") -> np.ndarray:
    """Boolean mask of the nodes a region selector picks.

    {box: {min: [x, y, z], max: [x, y, z]}}       nodes inside an axis-aligned box [m]
    {sphere: {center: [x, y, z], radius: r}}       nodes inside a ball [m]
    {slab: {axis: x|y|z, end: min|max, thickness: t}}  nodes within t [m] of the body's
                                                    lowest (min) or highest (max) coordinate
    """
    selector = fields.mapping(selector, where)
    if len(selector) != 1:
        raise SceneError(f"{where}: each selector has exactly one kind (box, sphere, slab), got {fields.key_names(selector)}")
    (kind, args), = selector.items()
    if kind == "box":
        args = fields.mapping(args, f"{where}.box", {"min", "max"})
        lo = fields.vector3(fields.require(args, "min", f"{where}.box"), f"{where}.box.min")
        hi = fields.vector3(fields.require(args, "max", f"{where}.box"), f"{where}.box.max")
        return np.all((vertices >= lo) & (vertices <= hi), axis=1)
    if kind == "sphere":
        args = fields.mapping(args, f"{where}.sphere", {"center", "radius"})
        c = fields.vector3(fields.require(args, "center", f"{where}.sphere"), f"{where}.sphere.center")
        r = fields.number(fields.require(args, "radius", f"{where}.sphere"), f"{where}.sphere.radius", positive=True)
        return np.linalg.norm(vertices - c, axis=1) <= r
    if kind == "slab":
        args = fields.mapping(args, f"{where}.slab", {"axis", "end", "thickness"})
        axis = fields.string(fields.require(args, "axis", f"{where}.slab"), f"{where}.slab.axis", tuple(AXES))
        end = fields.string(args.get("end", "min"), f"{where}.slab.end", ("min", "max"))
        t = fields.number(fields.require(args, "thickness", f"{where}.slab"), f"{where}.slab.thickness", minimum=0.0)
        coord = vertices[:, AXES[axis]]
        return coord <= coord.min() + t if end == "min" else coord >= coord.max() - t
    raise SceneError(f"{where}: selector kind {fields.show(kind)}; allowed: box, sphere, slab")
