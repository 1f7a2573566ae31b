"""Scenes: a YAML description of one simulation (mesh, material, constraints, solver, metrics).

    scene = load_scene("cantilever", resolution="35k")
    model = scene.build_model(device="cpu")
    solver = scene.make_solver(model)

Built-in scenes live in `gfem_sim/scenes/*.yaml`; a path to another YAML file works the same way.
Files are read with `yaml.safe_load` (data only) and checked field by field: an unknown key, a
wrong type or an out-of-range value raises `SceneError` naming the field. Each scene has a
resolution knob: "5k", "35k", "160k" (approximate tet counts) or any integer target.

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

import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from . import mesh as meshes
from .errors import GfemError, SceneError
from .material import Material
from .model import build_model
from .solver import SOLVERS, make_solver

__all__ = ["BUILTIN_SCENES", "RESOLUTIONS", "Scene", "builtin_scene_names", "load_scene", "select_nodes"]

RESOLUTIONS = {"5k": 5_000, "35k": 35_000, "160k": 160_000}
_TOP_KEYS = {"name", "description", "mesh", "material", "fixed", "moving", "fracture", "probes", "tools", "gravity", "dt",
             "steps", "solver", "resolution", "metrics"}
_METRICS = {"tip_deflection", "volume_change", "pieces"}


def builtin_scene_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("gfem_sim.scenes").iterdir() if p.name.endswith(".yaml"))


BUILTIN_SCENES = builtin_scene_names()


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
        from .state import Control

        control = Control(model)
        if self.fixed_velocity is not None:
            control.set_fixed_velocity(self.fixed_velocity)
        control.set_tools(self.tools_at(self.dt))
        return control

    def tools_at(self, time: float) -> list:
        """The scripted tools moved to `time` [s] (each along its constant velocity)."""
        from dataclasses import replace

        return [replace(tool, position=tool.position + time * velocity) for tool, velocity in self.tools]

    def make_solver(self, model, **overrides):
        """The scene's solver, with CLI-style overrides (None values are ignored).

        Naming another solver than the scene's starts from that solver's defaults: the scene's
        multigrid settings do not carry over to, say, the direct reference.
        """
        overrides = {k: v for k, v in overrides.items() if v is not None}
        cfg = dict(self.solver)
        if overrides.get("name", cfg.get("name")) != cfg.get("name", "multigrid"):
            cfg = {}
        cfg.update(overrides)
        return solver_from_config(cfg, model)


_SOLVER_OPTIONS = {
    "multigrid": {"grid", "preset", "smoother", "pre_sweeps", "post_sweeps", "coarse_solver", "coarse_iterations", "cycles", "newton_iterations"},
    "pcg": {"iterations", "tol", "newton_iterations"},
    "jacobi": {"sweeps", "newton_iterations"},
    "direct": {"newton_iterations"},
}


def solver_from_config(cfg: dict, model):
    """Build a solver from a scene's `solver:` mapping."""
    cfg = dict(cfg)
    name = cfg.pop("name", "multigrid")
    if name not in SOLVERS:
        raise SceneError(f"solver.name is {name!r}; allowed: {', '.join(SOLVERS)}")
    unknown = set(cfg) - _SOLVER_OPTIONS[name]
    if unknown:
        raise SceneError(f"solver: {sorted(unknown)} do not apply to solver {name!r}; it takes {sorted(_SOLVER_OPTIONS[name])}")
    if name == "multigrid":
        from .multigrid import PRESETS, MultigridOptions

        preset = cfg.pop("preset", "paper")
        if preset not in PRESETS:
            raise SceneError(f"solver.preset is {preset!r}; allowed: {', '.join(PRESETS)}")
        grid = cfg.pop("grid", "50/all")
        newton = {k: cfg.pop(k) for k in ("newton_iterations",) if k in cfg}
        options = MultigridOptions(**{**PRESETS[preset].__dict__, **cfg})
        return make_solver("multigrid", model, grid=grid, options=options, **newton)
    return make_solver(name, model, **cfg)


# -- field checks ------------------------------------------------------------------------------


def _require(d: dict, key: str, where: str):
    if key not in d:
        raise SceneError(f"{where}.{key} is missing")
    return d[key]


def _number(value, where: str, *, positive=False, integer=False, minimum=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SceneError(f"{where} must be finite, got {value!r}")
    if integer and int(value) != value:
        raise SceneError(f"{where} must be an integer, got {value!r}")
    if positive and value <= 0:
        raise SceneError(f"{where} must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise SceneError(f"{where} must be >= {minimum}, got {value!r}")
    return int(value) if integer else float(value)


def _vector3(value, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where} must be a list of 3 numbers, got {value!r}")
    return np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)])


def _mapping(value, where: str, allowed: set | None = None) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"{where} must be a mapping, got {type(value).__name__}")
    if allowed is not None:
        unknown = set(value) - allowed
        if unknown:
            raise SceneError(f"{where}: unknown field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return value


def _resolution(value) -> int:
    if isinstance(value, str):
        if value not in RESOLUTIONS:
            raise SceneError(f"resolution is {value!r}; use one of {', '.join(RESOLUTIONS)} or an integer tet count")
        return RESOLUTIONS[value]
    return _number(value, "resolution", integer=True, minimum=6)


# -- meshes ------------------------------------------------------------------------------------


def _build_mesh(spec: dict, target: int, base: Path) -> meshes.TetMesh:
    kind = _require(spec, "type", "mesh")
    if kind == "beam":
        _mapping(spec, "mesh", {"type", "length", "width", "height"})
        L, W, H = (_number(_require(spec, k, "mesh"), f"mesh.{k}", positive=True) for k in ("length", "width", "height"))
        return meshes.beam(L, W, H, cells=meshes.cells_for_tet_count(target, aspect=(L, W, H)))
    if kind == "box":
        _mapping(spec, "mesh", {"type", "size", "origin", "remove", "grading"})
        size = _vector3(_require(spec, "size", "mesh"), "mesh.size")
        if np.any(size <= 0):
            raise SceneError(f"mesh.size must be positive, got {size.tolist()}")
        origin = _vector3(spec.get("origin", [0, 0, 0]), "mesh.origin")
        cells = meshes.cells_for_tet_count(target, aspect=tuple(size))
        if "grading" in spec:
            # Cells shrink towards a focus point (where a tool touches), growing `ratio`-fold outwards.
            g = _mapping(spec["grading"], "mesh.grading", {"focus", "ratio"})
            focus = _vector3(_require(g, "focus", "mesh.grading"), "mesh.grading.focus")
            ratio = _number(g.get("ratio", 4.0), "mesh.grading.ratio", minimum=1.0)
            axes = [meshes.graded_axis(origin[i], origin[i] + size[i], cells[i], focus[i], ratio) for i in range(3)]
            box = meshes.tensor_box(*axes)
        else:
            box = meshes.box(size, cells, origin)
        return _remove_tets(box, spec.get("remove", []))
    if kind == "sphere":
        _mapping(spec, "mesh", {"type", "radius", "center"})
        r = _number(_require(spec, "radius", "mesh"), "mesh.radius", positive=True)
        center = _vector3(spec.get("center", [0, 0, 0]), "mesh.center")
        cells = meshes.cells_for_tet_count(target, fill=math.pi / 6.0)[0]
        return meshes.sphere(r, max(cells, 2), center)
    if kind == "file":
        _mapping(spec, "mesh", {"type", "path", "cells_across"})
        path = Path(str(_require(spec, "path", "mesh")))
        path = (base / path) if not path.is_absolute() else path
        if path.suffix.lower() in meshes.SURFACE_EXTENSIONS:
            cells = spec.get("cells_across")
            if cells is None:
                cells = meshes.cells_for_tet_count(target, fill=0.5)[0]
            return meshes.from_surface(path, cells_across=_number(cells, "mesh.cells_across", integer=True, minimum=2))
        return meshes.load(path)
    raise SceneError(f"mesh.type is {kind!r}; allowed: beam, box, sphere, file")


def _remove_tets(mesh: meshes.TetMesh, selectors) -> meshes.TetMesh:
    """The mesh without the tets whose centroid lies in any of the regions (notches, holes)."""
    if not isinstance(selectors, list):
        raise SceneError("mesh.remove must be a list of region selectors")
    if not selectors:
        return mesh
    centroids = mesh.vertices[mesh.tets].mean(axis=1)
    drop = np.zeros(mesh.tet_count, bool)
    for i, selector in enumerate(selectors):
        drop |= select_nodes(centroids, selector, f"mesh.remove[{i}]")
    if drop.all():
        raise SceneError("mesh.remove removes every tet")
    vertices, tets = meshes.remove_unused_vertices(mesh.vertices, mesh.tets[~drop])
    return meshes.validate(vertices, tets)


# -- region selectors --------------------------------------------------------------------------

_AXES = {"x": 0, "y": 1, "z": 2}


def select_nodes(vertices: np.ndarray, selector: dict, where: str = "fixed") -> np.ndarray:
    """Boolean mask of the nodes a region selector picks.

    {box: {min: [x, y, z], max: [x, y, z]}}       nodes inside an axis-aligned box [m]
    {sphere: {center: [x, y, z], radius: r}}       nodes inside a ball [m]
    {slab: {axis: x|y|z, end: min|max, thickness: t}}  nodes within t [m] of the body's
                                                    lowest (min) or highest (max) coordinate
    """
    selector = _mapping(selector, where)
    if len(selector) != 1:
        raise SceneError(f"{where}: each selector has exactly one kind (box, sphere, slab), got {sorted(selector)}")
    (kind, args), = selector.items()
    if kind == "box":
        args = _mapping(args, f"{where}.box", {"min", "max"})
        lo = _vector3(_require(args, "min", f"{where}.box"), f"{where}.box.min")
        hi = _vector3(_require(args, "max", f"{where}.box"), f"{where}.box.max")
        return np.all((vertices >= lo) & (vertices <= hi), axis=1)
    if kind == "sphere":
        args = _mapping(args, f"{where}.sphere", {"center", "radius"})
        c = _vector3(_require(args, "center", f"{where}.sphere"), f"{where}.sphere.center")
        r = _number(_require(args, "radius", f"{where}.sphere"), f"{where}.sphere.radius", positive=True)
        return np.linalg.norm(vertices - c, axis=1) <= r
    if kind == "slab":
        args = _mapping(args, f"{where}.slab", {"axis", "end", "thickness"})
        axis = _require(args, "axis", f"{where}.slab")
        if axis not in _AXES:
            raise SceneError(f"{where}.slab.axis is {axis!r}; allowed: x, y, z")
        end = args.get("end", "min")
        if end not in ("min", "max"):
            raise SceneError(f"{where}.slab.end is {end!r}; allowed: min, max")
        t = _number(_require(args, "thickness", f"{where}.slab"), f"{where}.slab.thickness", minimum=0.0)
        coord = vertices[:, _AXES[axis]]
        return coord <= coord.min() + t if end == "min" else coord >= coord.max() - t
    raise SceneError(f"{where}: selector kind {kind!r}; allowed: box, sphere, slab")


# -- loading -----------------------------------------------------------------------------------


class _SceneLoader(yaml.SafeLoader):
    """yaml.safe_load, but with YAML 1.2 floats: PyYAML alone reads `1.0e8` as a string."""


_SceneLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _read_yaml(name_or_path) -> tuple[dict, Path]:
    path = Path(str(name_or_path))
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise SceneError(f"scene file {str(path)!r} does not exist")
        text, base = path.read_text(), path.resolve().parent
    else:
        if str(name_or_path) not in BUILTIN_SCENES:
            raise SceneError(f"unknown scene {str(name_or_path)!r}; built-in scenes: {', '.join(BUILTIN_SCENES)} (or a .yaml path)")
        res = resources.files("gfem_sim.scenes") / f"{name_or_path}.yaml"
        text, base = res.read_text(), Path(str(res)).parent
    try:
        data = yaml.load(text, Loader=_SceneLoader)  # a SafeLoader: data only, no objects
    except yaml.YAMLError as exc:
        raise SceneError(f"scene {str(name_or_path)!r} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise SceneError(f"scene {str(name_or_path)!r} must be a YAML mapping at the top level")
    return data, base


def load_scene(name_or_path, resolution=None) -> Scene:
    """Load a built-in scene by name or a scene YAML file; `resolution` overrides the file's."""
    data, base = _read_yaml(name_or_path)
    _mapping(data, "scene", _TOP_KEYS)
    name = str(data.get("name", Path(str(name_or_path)).stem))
    target = _resolution(resolution if resolution is not None else data.get("resolution", "5k"))
    mesh_spec = _mapping(_require(data, "mesh", "scene"), "mesh")
    try:
        mesh = _build_mesh(mesh_spec, target, base)
    except SceneError:
        raise
    except GfemError as exc:
        raise SceneError(f"mesh: {exc}") from None

    mat = _mapping(_require(data, "material", "scene"), "material",
                   {"model", "youngs_modulus", "poisson_ratio", "density", "rayleigh_alpha", "rayleigh_beta", "tensile_strength"})
    material = Material(**mat)

    fixed = data.get("fixed", [])
    if not isinstance(fixed, list):
        raise SceneError("fixed must be a list of region selectors")
    constrained = np.zeros((mesh.node_count, 3), bool)
    for i, selector in enumerate(fixed):
        selector = dict(_mapping(selector, f"fixed[{i}]"))
        components = selector.pop("components", ["x", "y", "z"])
        if not isinstance(components, list) or not components or not set(components) <= set(_AXES):
            raise SceneError(f"fixed[{i}].components must be a non-empty list drawn from x, y, z, got {components!r}")
        nodes = select_nodes(mesh.vertices, selector, f"fixed[{i}]")
        for c in components:
            constrained[nodes, _AXES[c]] = True
    moving = data.get("moving", [])
    if not isinstance(moving, list):
        raise SceneError("moving must be a list of {region: selector, velocity: [vx, vy, vz]}")
    velocity = np.zeros((mesh.node_count, 3))
    for i, item in enumerate(moving):
        item = _mapping(item, f"moving[{i}]", {"region", "velocity"})
        nodes = select_nodes(mesh.vertices, _require(item, "region", f"moving[{i}]"), f"moving[{i}].region")
        velocity[nodes] = _vector3(_require(item, "velocity", f"moving[{i}]"), f"moving[{i}].velocity")
        constrained[nodes] = True
    fracture = _mapping(data.get("fracture", {}), "fracture", {"radius"})
    radius = _number(fracture.get("radius", 0.0), "fracture.radius", minimum=0.0)
    if fracture and material.tensile_strength is None:
        raise SceneError("fracture settings given but material.tensile_strength is missing")
    probes = _probes(data.get("probes", {}), mesh.vertices)
    tools = _tools(data.get("tools", []), mesh, material)

    gravity = _vector3(data.get("gravity", [0.0, 0.0, -9.81]), "gravity")
    dt = _number(data.get("dt", 0.01), "dt", positive=True)
    steps = _number(data.get("steps", 100), "steps", integer=True, minimum=0)
    solver = dict(_mapping(data.get("solver", {"name": "multigrid"}), "solver"))
    solver_name = solver.get("name", "multigrid")
    if solver_name not in _SOLVER_OPTIONS:
        raise SceneError(f"solver.name is {solver_name!r}; allowed: {', '.join(_SOLVER_OPTIONS)}")
    _mapping(solver, "solver", _SOLVER_OPTIONS[solver_name] | {"name"})
    metrics = data.get("metrics", [])
    if not isinstance(metrics, list) or not set(metrics) <= _METRICS:
        raise SceneError(f"metrics must be a list drawn from {sorted(_METRICS)}, got {metrics!r}")
    if constrained.all():
        raise SceneError("fixed/moving regions hold every node: nothing left to simulate")
    return Scene(name, mesh, material, constrained.all(axis=1), gravity, dt, steps, solver, list(metrics), target, data,
                 dict(mesh_spec), constrained=constrained, fixed_velocity=velocity if moving else None,
                 fracture_radius=radius, probes=probes, tools=tools)


def _tools(spec, mesh, material) -> list:
    """Scripted tools. stiffness: kappa [N/m^3] or "auto" = 100 E / h (h: mean edge length), which
    keeps the penetration two orders below the elastic deformation over one element."""
    from .contact import Tool

    if not isinstance(spec, list):
        raise SceneError("tools must be a list")
    edges = mesh.edges
    h = float(np.linalg.norm(mesh.vertices[edges[:, 1]] - mesh.vertices[edges[:, 0]], axis=1).mean())
    tools = []
    for i, t in enumerate(spec):
        where = f"tools[{i}]"
        t = _mapping(t, where, {"shape", "radius", "half_length", "position", "orientation", "velocity", "stiffness"})
        stiffness = t.get("stiffness", "auto")
        kappa = 100.0 * material.youngs_modulus / h if stiffness == "auto" else _number(stiffness, f"{where}.stiffness", positive=True)
        orientation = t.get("orientation", [0.0, 0.0, 0.0, 1.0])
        if not isinstance(orientation, list) or len(orientation) != 4:
            raise SceneError(f"{where}.orientation must be a quaternion [x, y, z, w]")
        try:
            tool = Tool(shape=t.get("shape", "sphere"), radius=_number(_require(t, "radius", where), f"{where}.radius", positive=True),
                        half_length=_number(t.get("half_length", 0.0), f"{where}.half_length", minimum=0.0), stiffness=kappa,
                        position=_vector3(_require(t, "position", where), f"{where}.position"),
                        orientation=np.array([_number(v, f"{where}.orientation[{k}]") for k, v in enumerate(orientation)]))
        except GfemError as exc:
            raise SceneError(f"{where}: {exc}") from None
        tools.append((tool, _vector3(t.get("velocity", [0.0, 0.0, 0.0]), f"{where}.velocity")))
    return tools


def _probes(spec, vertices) -> dict:
    """Probe definitions -> node masks. Kinds: `force` (sum of reaction forces of a node set along
    an axis) and `distance` (mean position of set b minus set a along an axis)."""
    spec = _mapping(spec, "probes")
    probes = {}
    for name, p in spec.items():
        where = f"probes.{name}"
        p = _mapping(p, where, {"kind", "nodes", "a", "b", "axis"})
        kind = _require(p, "kind", where)
        axis = _require(p, "axis", where)
        if axis not in _AXES:
            raise SceneError(f"{where}.axis is {axis!r}; allowed: x, y, z")
        if kind == "force":
            nodes = select_nodes(vertices, _require(p, "nodes", where), f"{where}.nodes")
            if not nodes.any():
                raise SceneError(f"{where}.nodes selects no node")
            probes[name] = {"kind": kind, "nodes": nodes, "axis": _AXES[axis]}
        elif kind == "distance":
            a = select_nodes(vertices, _require(p, "a", where), f"{where}.a")
            b = select_nodes(vertices, _require(p, "b", where), f"{where}.b")
            if not a.any() or not b.any():
                raise SceneError(f"{where}: node set a or b is empty")
            probes[name] = {"kind": kind, "a": a, "b": b, "axis": _AXES[axis]}
        else:
            raise SceneError(f"{where}.kind is {kind!r}; allowed: force, distance")
    return probes
