"""Scenes: a YAML description of one simulation (mesh, material, constraints, solver, metrics).

    scene = load_scene("cantilever", resolution="35k")
    model = scene.build_model(device="cpu")
    solver = scene.make_solver(model)

Built-in scenes live in `gfem_sim/scenes/*.yaml`; a path to another YAML file works the same way.
Files are read with a `yaml.SafeLoader` subclass (data only: `!!python/...` and other object tags
are refused) and checked field by field: an unknown key, a wrong type or an out-of-range value
raises `SceneError` (or `MaterialError` for `material.*`) naming the field. Each scene has a
resolution knob: "5k", "35k", "160k" (approximate tet counts) or any integer target up to
`MAX_RESOLUTION`.

Limits, checked before anything is built: a scene file is at most `MAX_SCENE_BYTES` (1 MiB);
its YAML may nest at most `MAX_YAML_DEPTH` levels and, with anchors and aliases (`&a` / `*a`,
`<<: *a`) expanded, hold at most `MAX_YAML_NODES` nodes (a "billion laughs" file is refused
without being expanded; a recursive alias is refused too).

Mesh files (`mesh: {type: file, path: ...}`): a relative `path` is looked up in the scene
file's folder, then in each folder of the environment variable `GFEM_DATA_PATH`
(`os.pathsep`-separated, like PATH). Wherever it is found, the path, with `..` and symlinks
resolved (`Path.resolve()`), must lie inside the scene file's folder (or below it) or inside one
of the `GFEM_DATA_PATH` folders; an absolute path elsewhere, a `../` escape or a symlink
pointing out is refused with a `SceneError` naming `mesh.path` and the allowed folders. (TetGen
`.node`/`.ele` pairs: both files are checked.) Built-in scenes use no mesh files. Surface files
(`.obj`, `.stl`, ...) must be closed (watertight); tet files must be conforming (no face shared
by more than two tets, no two tets overlapping across a face: a folded, inverted element).

Example (the built-in cantilever):

    name: cantilever
    mesh: {type: beam, length: 1.0, width: 0.1, height: 0.1}
    material: {model: corotated, youngs_modulus: 1.0e8, poisson_ratio: 0.3, density: 1000}
    fixed: [{slab: {axis: x, end: min, thickness: 1.0e-6}}]
    gravity: [0, 0, -9.81]
    dt: 0.01
    steps: 100
    solver: {name: multigrid, grid: 50/all, preset: paper, newton_iterations: 1}
    resolution: 5k
    metrics: [tip_deflection]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gfem_sim.errors import GfemError, SceneError
from gfem_sim.fem.contact import TOOL_SHAPES, Tool
from gfem_sim.fem.material import Material
import gfem_sim.mesh as meshes
from gfem_sim.model import build_model
from gfem_sim.scene import fields, safe_yaml
from gfem_sim.scene.mesh_spec import build_mesh
from gfem_sim.scene.selectors import AXES, select_nodes
from gfem_sim.scene.solver_options import solver_from_config, solver_spec
from gfem_sim.state import Control

__all__ = ["Scene", "load_scene"]

_TOP_KEYS = {"name", "description", "mesh", "material", "fixed", "moving", "fracture", "probes", "tools", "gravity", "dt",
             "steps", "solver", "resolution", "metrics"}
_METRICS = {"tip_deflection", "volume_change", "pieces"}


@dataclass
class Scene:
    """A loaded, validated scene: everything needed to build a model and a solver."""

    name: str
    mesh: meshes.TetMesh
    material: Material
    fixed_mask: np.ndarray
    gravity: np.ndarray
    dt: float
    steps: int
    solver: dict
    metrics: list[str]
    resolution: int
    source: dict = field(repr=False)
    mesh_spec: dict = field(repr=False, default_factory=dict)
    constrained: np.ndarray | None = None
    """Dirichlet components (node_count, 3) bool; `fixed_mask` is the nodes held in all three."""
    fixed_velocity: np.ndarray | None = None
    """Velocity imposed on each Dirichlet node [m/s], (node_count, 3): zero for `fixed`, the
    region's velocity for `moving` (a clamp pulling, a striker pressing)."""
    fracture_radius: float = 0.0
    """R_d [m] of the fracture stress averaging."""
    base: Path | None = None
    """Folder of the scene file (mesh paths are relative to it); None for built-in scenes."""
    tools: list = field(default_factory=list)
    """Scripted rigid tools: (contact.Tool at t = 0, velocity [m/s] (3,))."""
    probes: dict = field(default_factory=dict)
    """Named node sets measured every step: {"load": {"nodes": mask, "axis": 2},
    "opening": {"a": mask, "b": mask, "axis": 0}} (see metrics.probe_values)."""

    def build_model(self, device=None):
        constraints = self.fixed_mask if self.constrained is None else self.constrained
        return build_model(self.mesh, self.material, constraints, self.gravity, device=device,
                           fracture_radius=self.fracture_radius)

    def make_control(self, model):
        control = Control(model)
        if self.fixed_velocity is not None:
            control.set_fixed_velocity(self.fixed_velocity)
        control.set_tools(self.tools_at(self.dt), previous=self.tools_at(0.0))
        return control

    def tools_at(self, time: float) -> list:
        """The scripted tools moved to `time` [s] (each along its constant velocity)."""
        from dataclasses import replace

        return [replace(tool, position=tool.position + time * velocity) for tool, velocity in self.tools]

    def make_solver(self, model, **overrides):
        """The scene's solver, with CLI-style overrides (None values are ignored).

        Naming another solver than the scene's starts from that solver's defaults: the scene's
        multigrid settings do not carry over to, say, the direct reference. `solver: auto` is
        chosen by measurement: `gfem_sim.auto.make_scene_solver` builds it.
        """
        overrides = {k: v for k, v in overrides.items() if v is not None}
        cfg = dict(self.solver)
        if overrides.get("name", cfg.get("name")) != cfg.get("name", "multigrid"):
            cfg = {}
        cfg.update(overrides)
        return solver_from_config(cfg, model)

    def at_resolution(self, resolution) -> "Scene":
        """This scene rebuilt at another `resolution` (same file, same material)."""
        from dataclasses import replace

        return replace(_scene_from_data(self.source, self.base, resolution, self.name), material=self.material)


def load_scene(name_or_path, resolution=None) -> Scene:
    """Load a built-in scene by name or a scene YAML file; `resolution` overrides the file's.

    Raises SceneError (or MaterialError, for `material.*`; both GfemError) naming the field for
    anything missing, mistyped, out of range or outside the allowed folders.
    """
    data, base = safe_yaml.read_yaml(name_or_path)
    return _scene_from_data(data, base, resolution, Path(str(name_or_path)).stem)


def _scene_from_data(data: dict, base, resolution, default_name: str) -> Scene:
    fields.mapping(data, "scene", _TOP_KEYS)
    name = data.get("name", default_name)
    if isinstance(name, (int, float)) and not isinstance(name, bool):
        name = str(name)
    name = fields.string(name, "name")
    if "description" in data:
        fields.string(data["description"], "description")
    file_target = fields.resolution(data.get("resolution", "5k"))
    target = file_target if resolution is None else fields.resolution(resolution, "resolution (argument)")
    mesh_spec = fields.mapping(fields.require(data, "mesh", "scene"), "mesh")
    try:
        mesh = build_mesh(mesh_spec, target, base)
    except SceneError:
        raise
    except GfemError as exc:
        raise SceneError(f"mesh: {exc}") from None

    mat = fields.mapping(fields.require(data, "material", "scene"), "material",
                   {"model", "youngs_modulus", "poisson_ratio", "density", "rayleigh_alpha", "rayleigh_beta", "tensile_strength",
                    "yield_strain", "hardening", "fracture_strain", "friction"})
    material = Material(**mat)

    fixed = data.get("fixed", [])
    if not isinstance(fixed, list):
        raise SceneError(f"fixed must be a list of region selectors, got {type(fixed).__name__}")
    constrained = np.zeros((mesh.node_count, 3), bool)
    for i, selector in enumerate(fixed):
        selector = dict(fields.mapping(selector, f"fixed[{i}]"))
        components = selector.pop("components", ["x", "y", "z"])
        if (not isinstance(components, list) or not components
                or not all(isinstance(c, str) and c in AXES for c in components)):
            raise SceneError(f"fixed[{i}].components must be a non-empty list drawn from x, y, z, got {fields.show(components)}")
        nodes = select_nodes(mesh.vertices, selector, f"fixed[{i}]")
        for c in components:
            constrained[nodes, AXES[c]] = True
    moving = data.get("moving", [])
    if not isinstance(moving, list):
        raise SceneError(f"moving must be a list of {{region: selector, velocity: [vx, vy, vz]}}, got {type(moving).__name__}")
    velocity = np.zeros((mesh.node_count, 3))
    for i, item in enumerate(moving):
        item = fields.mapping(item, f"moving[{i}]", {"region", "velocity"})
        nodes = select_nodes(mesh.vertices, fields.require(item, "region", f"moving[{i}]"), f"moving[{i}].region")
        velocity[nodes] = fields.vector3(fields.require(item, "velocity", f"moving[{i}]"), f"moving[{i}].velocity")
        constrained[nodes] = True
    fracture = fields.mapping(data.get("fracture", {}), "fracture", {"radius"})
    radius = fields.number(fracture.get("radius", 0.0), "fracture.radius", minimum=0.0)
    if fracture and material.tensile_strength is None:
        raise SceneError("fracture settings given but material.tensile_strength is missing")
    probes = _probes(data.get("probes", {}), mesh.vertices)
    tools = _tools(data.get("tools", []), mesh, material)

    gravity = fields.vector3(data.get("gravity", [0.0, 0.0, -9.81]), "gravity")
    dt = fields.number(data.get("dt", 0.01), "dt", positive=True)
    steps = fields.number(data.get("steps", 100), "steps", integer=True, minimum=0)
    solver = solver_spec(data.get("solver", {"name": "multigrid"}))
    metrics = data.get("metrics", [])
    if not isinstance(metrics, list) or not all(isinstance(m, str) and m in _METRICS for m in metrics):
        raise SceneError(f"metrics must be a list drawn from {sorted(_METRICS)}, got {fields.show(metrics)}")
    if constrained.all():
        raise SceneError("fixed/moving regions hold every node: nothing left to simulate")
    return Scene(name, mesh, material, constrained.all(axis=1), gravity, dt, steps, solver, list(metrics), target, data,
                 dict(mesh_spec), constrained=constrained, fixed_velocity=velocity if moving else None,
                 fracture_radius=radius, probes=probes, tools=tools, base=base)


def _tools(spec, mesh, material) -> list:
    """Scripted tools. stiffness: kappa [N/m^3] or "auto" = 100 E / h (h: mean edge length), which
    keeps the penetration two orders below the elastic deformation over one element; friction:
    Coulomb's mu (default material.friction); slip_velocity: eps_v [m/s] (contact.Tool)."""
    if not isinstance(spec, list):
        raise SceneError(f"tools must be a list, got {type(spec).__name__}")
    edges = mesh.edges
    h = float(np.linalg.norm(mesh.vertices[edges[:, 1]] - mesh.vertices[edges[:, 0]], axis=1).mean())
    tools = []
    for i, t in enumerate(spec):
        where = f"tools[{i}]"
        t = fields.mapping(t, where, {"shape", "radius", "half_length", "position", "orientation", "velocity", "stiffness",
                                      "friction", "slip_velocity"})
        stiffness = t.get("stiffness", "auto")
        kappa = 100.0 * material.youngs_modulus / h if stiffness == "auto" else fields.number(stiffness, f"{where}.stiffness", positive=True)
        orientation = t.get("orientation", [0.0, 0.0, 0.0, 1.0])
        if not isinstance(orientation, list) or len(orientation) != 4:
            raise SceneError(f"{where}.orientation must be a quaternion [x, y, z, w], got {fields.show(orientation)}")
        shape = fields.string(t.get("shape", "sphere"), f"{where}.shape", tuple(TOOL_SHAPES))
        try:
            tool = Tool(shape=shape, radius=fields.number(fields.require(t, "radius", where), f"{where}.radius", positive=True),
                        half_length=fields.number(t.get("half_length", 0.0), f"{where}.half_length", minimum=0.0), stiffness=kappa,
                        position=fields.vector3(fields.require(t, "position", where), f"{where}.position"),
                        orientation=np.array([fields.number(v, f"{where}.orientation[{k}]") for k, v in enumerate(orientation)]),
                        friction=fields.number(t.get("friction", material.friction), f"{where}.friction", minimum=0.0),
                        slip_velocity=fields.number(t.get("slip_velocity", 1.0e-3), f"{where}.slip_velocity", positive=True))
        except GfemError as exc:
            raise SceneError(f"{where}: {exc}") from None
        tools.append((tool, fields.vector3(t.get("velocity", [0.0, 0.0, 0.0]), f"{where}.velocity")))
    return tools


def _probes(spec, vertices) -> dict:
    """Probe definitions -> node masks. Kinds: `force` (sum of reaction forces of a node set along
    an axis) and `distance` (mean position of set b minus set a along an axis)."""
    spec = fields.mapping(spec, "probes")
    probes = {}
    for name, p in spec.items():
        if not isinstance(name, str):
            raise SceneError(f"probes: probe names must be strings, got {fields.show(name)}")
        where = f"probes.{name}"
        p = fields.mapping(p, where, {"kind", "nodes", "a", "b", "axis"})
        kind = fields.string(fields.require(p, "kind", where), f"{where}.kind", ("force", "distance"))
        axis = fields.string(fields.require(p, "axis", where), f"{where}.axis", tuple(AXES))
        if kind == "force":
            nodes = select_nodes(vertices, fields.require(p, "nodes", where), f"{where}.nodes")
            if not nodes.any():
                raise SceneError(f"{where}.nodes selects no node")
            probes[name] = {"kind": kind, "nodes": nodes, "axis": AXES[axis]}
        elif kind == "distance":
            a = select_nodes(vertices, fields.require(p, "a", where), f"{where}.a")
            b = select_nodes(vertices, fields.require(p, "b", where), f"{where}.b")
            if not a.any() or not b.any():
                raise SceneError(f"{where}: node set a or b is empty")
            probes[name] = {"kind": kind, "a": a, "b": b, "axis": AXES[axis]}
        else:
            raise SceneError(f"{where}.kind is {kind!r}; allowed: force, distance")
    return probes