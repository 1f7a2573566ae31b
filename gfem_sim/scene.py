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

import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from . import mesh as meshes
from .errors import GfemError, SceneError
from .hierarchy import CLUSTERINGS
from .material import Material
from .model import build_model
from .multigrid import COARSE_SOLVERS, PRESETS
from .smoothers import SMOOTHERS
from .solver import SOLVERS, make_solver
from . import explicit as _explicit  # noqa: E402,F401 (registers solver "explicit")

__all__ = ["BUILTIN_SCENES", "DATA_PATH_ENV", "MAX_RESOLUTION", "MAX_SCENE_BYTES", "RESOLUTIONS", "Scene",
           "allowed_mesh_folders", "builtin_scene_names", "load_scene", "select_nodes"]

RESOLUTIONS = {"5k": 5_000, "35k": 35_000, "160k": 160_000}
MAX_RESOLUTION = 20_000_000
"""Largest integer `resolution` (target tet count) a scene may ask for."""
MAX_CELLS_ACROSS = 400
"""Largest `mesh.cells_across` of a surface file (the lattice is cells_across^3 cubes at most)."""
MAX_SCENE_BYTES = 1 << 20
"""Largest scene file read (bytes); a larger one is refused before parsing."""
MAX_YAML_NODES = 20_000
"""Most YAML nodes a scene may hold, with its aliases expanded (a billion-laughs guard); real
scenes hold a few hundred."""
MAX_YAML_DEPTH = 64
"""Deepest YAML nesting a scene may have (real scenes need about 6)."""
DATA_PATH_ENV = "GFEM_DATA_PATH"
"""Environment variable: extra folders (os.pathsep-separated) scene mesh files may come from."""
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
        if cfg.get("name") == "auto":
            # Measured on this model's device, on this mesh (no coarser sim mesh: the caller holds
            # this model); `gfem run` also tries coarser sim meshes (auto.choose).
            from .auto import choose

            choice = choose(self, model.device, coarsen=False)
            cfg = {**choice.solver, **{k: v for k, v in overrides.items() if k != "name"}}
            solver = solver_from_config(cfg, model)
            solver.auto_report = choice.report()
            return solver
        cfg.update(overrides)
        return solver_from_config(cfg, model)

    def at_resolution(self, resolution) -> "Scene":
        """This scene rebuilt at another `resolution` (same file, same material)."""
        from dataclasses import replace

        return replace(_scene_from_data(self.source, self.base, resolution, self.name), material=self.material)


_SOLVER_OPTIONS = {
    "multigrid": {"grid", "preset", "smoother", "pre_sweeps", "post_sweeps", "coarse_solver", "coarse_iterations", "cycles", "newton_iterations",
                  "clustering"},
    "pcg": {"iterations", "tol", "newton_iterations"},
    "jacobi": {"sweeps", "newton_iterations"},
    "direct": {"newton_iterations"},
    "explicit": {"substeps"},
    "auto": {"accuracy", "budget_ms", "calibration_steps", "coarsen"},
}


def solver_from_config(cfg: dict, model):
    """Build a solver from a scene's `solver:` mapping."""
    cfg = dict(cfg)
    name = cfg.pop("name", "multigrid")
    if name == "auto":
        raise SceneError("solver 'auto' is chosen per scene by measurement: build it with Scene.make_solver")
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
        extra = {k: cfg.pop(k) for k in ("newton_iterations", "clustering") if k in cfg}
        options = MultigridOptions(**{**PRESETS[preset].__dict__, **cfg})
        return make_solver("multigrid", model, grid=grid, options=options, **extra)
    return make_solver(name, model, **cfg)


# -- field checks ------------------------------------------------------------------------------


def _show(value, limit: int = 80) -> str:
    """repr(value), cut short: a message quoting a whole malformed document helps no one."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _require(d: dict, key: str, where: str):
    if key not in d:
        raise SceneError(f"{where}.{key} is missing")
    return d[key]


def _number(value, where: str, *, positive=False, integer=False, minimum=None, maximum=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"{where} must be a number, got {_show(value)}")
    try:
        as_float = float(value)
    except OverflowError:  # an int beyond the float range
        raise SceneError(f"{where} is out of range, got {_show(value)}") from None
    if not math.isfinite(as_float):
        raise SceneError(f"{where} must be finite, got {value!r}")
    if integer and int(value) != value:
        raise SceneError(f"{where} must be an integer, got {value!r}")
    if positive and value <= 0:
        raise SceneError(f"{where} must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise SceneError(f"{where} must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise SceneError(f"{where} must be <= {maximum}, got {_show(value)}")
    return int(value) if integer else as_float


MIN_LENGTH, MAX_LENGTH = 1.0e-9, 1.0e6
"""Range of mesh lengths and |coordinates| [m] a scene may use (1 nm to 1000 km)."""


def _length(value, where: str) -> float:
    length = _number(value, where, positive=True)
    if not MIN_LENGTH <= length <= MAX_LENGTH:
        raise SceneError(f"{where} is {length:g} m; mesh lengths must be in [{MIN_LENGTH:g}, {MAX_LENGTH:g}] m")
    return length


def _point(value, where: str) -> np.ndarray:
    point = _vector3(value, where)
    if np.abs(point).max() > MAX_LENGTH:
        raise SceneError(f"{where} is {point.tolist()}; mesh coordinates must be within +-{MAX_LENGTH:g} m")
    return point


def _vector3(value, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where} must be a list of 3 numbers, got {_show(value)}")
    return np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)])


def _string(value, where: str, choices=None) -> str:
    """A string field, optionally one of `choices` (checked without hashing `value`)."""
    if not isinstance(value, str):
        allowed = f" ({', '.join(choices)})" if choices else ""
        raise SceneError(f"{where} must be a string{allowed}, got {_show(value)}")
    if choices is not None and value not in choices:
        raise SceneError(f"{where} is {_show(value)}; allowed: {', '.join(choices)}")
    return value


def _keys(keys) -> list[str]:
    """Sorted names of mapping keys of any type (YAML keys may be ints, None, bools, ...)."""
    return sorted(str(k) for k in keys)


def _mapping(value, where: str, allowed: set | None = None) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"{where} must be a mapping, got {type(value).__name__}")
    if allowed is not None:
        unknown = set(value) - allowed
        if unknown:
            raise SceneError(f"{where}: unknown field(s) {_keys(unknown)}; allowed: {sorted(allowed)}")
    return value


def _resolution(value, where: str = "resolution") -> int:
    if isinstance(value, str) and value.strip().isdigit():  # a tet count from the command line
        value = int(value)
    if isinstance(value, str):
        if value not in RESOLUTIONS:
            raise SceneError(f"{where} is {_show(value)}; use one of {', '.join(RESOLUTIONS)} or an integer tet count")
        return RESOLUTIONS[value]
    return _number(value, where, integer=True, minimum=6, maximum=MAX_RESOLUTION)


def _cells(target: int, *, aspect=(1.0, 1.0, 1.0), fill: float = 1.0, where: str = "mesh") -> tuple[int, int, int]:
    """Lattice cells for about `target` tets; SceneError where the shape is so elongated that
    one cell across its thinnest side already means far more tets than asked for."""
    cells = meshes.cells_for_tet_count(target, aspect=aspect, fill=fill)
    count = 6.0 * fill * float(np.prod(np.asarray(cells, dtype=float)))
    if count > 4.0 * target + 10_000:
        raise SceneError(
            f"{where}: side ratios {', '.join(f'{a:.3g}' for a in aspect)} are too extreme for resolution {target}: "
            f"the lattice would have about {count:.3g} tets")
    return cells


# -- meshes ------------------------------------------------------------------------------------


def _fork_tets(cells: dict) -> tuple[int, int]:
    """(tets, tets of the whole lattice with the slot filled) of a fork with these part cells."""
    n, gap, base, prong = cells["across"], cells["gap"], cells["base"], cells["prong"]
    kept = base * (2 * n + gap) * n + 2 * prong * n * n
    return 6 * kept, 6 * (base + prong) * (2 * n + gap) * n


def _fork_cells_across(target: int, prong_length, thickness, gap, base_length) -> int:
    """Cells across a prong for about `target` tets (the closest count, as a log ratio);
    SceneError where even one cell across means far more tets than asked for (as `_cells`), or a
    lattice (the slot's cubes are allocated before they are dropped) ten times larger still."""
    def tets(n):
        return _fork_tets(meshes.fork_cells(prong_length, thickness, gap, base_length, n))

    n = 1
    while tets(n)[0] < target:  # tets grow at least like n^2, so this ends by n ~ sqrt(target)
        n += 1
    if n > 1 and math.log(target / tets(n - 1)[0]) < math.log(tets(n)[0] / target):
        n -= 1
    kept, lattice = tets(n)
    limit = 4.0 * target + 10_000
    if kept > limit or lattice > 10.0 * limit:
        raise SceneError(
            f"mesh: fork prong_length, thickness, gap, base_length {prong_length:.3g}, {thickness:.3g}, {gap:.3g}, "
            f"{base_length:.3g} are too extreme for resolution {target}: the lattice would have about {lattice:.3g} tets")
    return n


def _build_mesh(spec: dict, target: int, base: Path) -> meshes.TetMesh:
    kind = _string(_require(spec, "type", "mesh"), "mesh.type", ("beam", "box", "sphere", "fork", "file"))
    if kind == "beam":
        _mapping(spec, "mesh", {"type", "length", "width", "height"})
        L, W, H = (_length(_require(spec, k, "mesh"), f"mesh.{k}") for k in ("length", "width", "height"))
        return meshes.beam(L, W, H, cells=_cells(target, aspect=(L, W, H)))
    if kind == "box":
        _mapping(spec, "mesh", {"type", "size", "origin", "remove", "grading"})
        size = _vector3(_require(spec, "size", "mesh"), "mesh.size")
        if np.any(size <= 0):
            raise SceneError(f"mesh.size must be positive, got {size.tolist()}")
        for i in range(3):
            _length(size[i], f"mesh.size[{i}]")
        origin = _point(spec.get("origin", [0, 0, 0]), "mesh.origin")
        cells = _cells(target, aspect=tuple(size))
        if "grading" in spec:
            # Cells shrink towards a focus point (where a tool touches), growing `ratio`-fold outwards.
            g = _mapping(spec["grading"], "mesh.grading", {"focus", "ratio"})
            focus = _vector3(_require(g, "focus", "mesh.grading"), "mesh.grading.focus")
            ratio = _number(g.get("ratio", 4.0), "mesh.grading.ratio", minimum=1.0, maximum=1.0e6)
            axes = [meshes.graded_axis(origin[i], origin[i] + size[i], cells[i], focus[i], ratio) for i in range(3)]
            box = meshes.tensor_box(*axes)
        else:
            box = meshes.box(size, cells, origin)
        return _remove_tets(box, spec.get("remove", []))
    if kind == "fork":
        _mapping(spec, "mesh", {"type", "prong_length", "thickness", "gap", "base_length"})
        dims = [_length(_require(spec, k, "mesh"), f"mesh.{k}") for k in ("prong_length", "thickness", "gap", "base_length")]
        return meshes.fork(*dims, cells_across=_fork_cells_across(target, *dims))
    if kind == "sphere":
        _mapping(spec, "mesh", {"type", "radius", "center"})
        r = _length(_require(spec, "radius", "mesh"), "mesh.radius")
        center = _point(spec.get("center", [0, 0, 0]), "mesh.center")
        cells = _cells(target, fill=math.pi / 6.0)[0]
        return meshes.sphere(r, max(cells, 2), center)
    # kind == "file"
    _mapping(spec, "mesh", {"type", "path", "cells_across"})
    raw = _require(spec, "path", "mesh")
    surface = isinstance(raw, str) and Path(raw).suffix.lower() in meshes.SURFACE_EXTENSIONS
    if "cells_across" in spec and not surface:
        raise SceneError(f"mesh.cells_across applies to surface files ({', '.join(sorted(meshes.SURFACE_EXTENSIONS))}) only")
    path = _mesh_path(raw, base)
    try:
        if surface:
            cells = spec.get("cells_across")
            if cells is None:
                cells = _cells(target, fill=0.5)[0]
            cells = _number(cells, "mesh.cells_across", integer=True, minimum=2, maximum=MAX_CELLS_ACROSS)
            return meshes.from_surface(path, cells_across=cells)
        mesh = meshes.load(path)
    except SceneError:
        raise
    except GfemError as exc:
        raise SceneError(f"mesh.path {raw!r}: {exc}") from None
    return mesh


def allowed_mesh_folders(base: Path | None = None) -> list[Path]:
    """The folders a scene's mesh files may come from: the scene file's own folder `base`
    (with its subfolders) and each folder of $GFEM_DATA_PATH, all resolved."""
    folders = [] if base is None else [Path(base).resolve()]
    for entry in os.environ.get(DATA_PATH_ENV, "").split(os.pathsep):
        if entry.strip():
            try:
                folders.append(Path(entry).expanduser().resolve())
            except (OSError, RuntimeError, ValueError):
                continue  # an unusable entry allows nothing
    return list(dict.fromkeys(folders))


def _inside(path: Path, folders: list[Path]) -> bool:
    return any(path == folder or path.is_relative_to(folder) for folder in folders)


def _mesh_path(raw, base: Path) -> Path:
    """The mesh file `raw` names (see the module docstring), as found in an allowed folder but
    not resolved; SceneError if it resolves outside the allowed folders or is not there."""
    if not isinstance(raw, str) or not raw.strip():
        raise SceneError(f"mesh.path must be a non-empty string (a file path), got {_show(raw)}")
    if "\0" in raw:
        raise SceneError(f"mesh.path {_show(raw)} contains a NUL character")
    folders = allowed_mesh_folders(base)
    allowed = ", ".join(str(f) for f in folders)
    given = Path(raw)
    candidates = [given] if given.is_absolute() else [folder / given for folder in folders]
    try:
        for candidate in candidates:
            resolved = candidate.resolve()
            if not _inside(resolved, folders):
                raise SceneError(
                    f"mesh.path {raw!r} resolves to {resolved}, outside the allowed folders ({allowed}); "
                    f"keep mesh files in the scene file's folder (or below it) or add their folder to ${DATA_PATH_ENV}")
            if candidate.suffix.lower() in (".node", ".ele"):  # TetGen: the other half is read too
                for partner in (candidate.with_suffix(".node"), candidate.with_suffix(".ele")):
                    partner_resolved = partner.resolve()
                    if not _inside(partner_resolved, folders):
                        raise SceneError(
                            f"mesh.path {raw!r}: {partner.name} resolves to {partner_resolved}, outside the "
                            f"allowed folders ({allowed})")
            if resolved.exists():
                return candidate  # as named: its suffix picks the reader, even through a symlink
    except (OSError, RuntimeError, ValueError) as exc:  # too long, a symlink loop, ...
        raise SceneError(f"mesh.path {raw!r} cannot be resolved: {exc}") from None
    raise SceneError(f"mesh.path {raw!r}: no such file (looked in {allowed})")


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
        raise SceneError(f"{where}: each selector has exactly one kind (box, sphere, slab), got {_keys(selector)}")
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
        axis = _string(_require(args, "axis", f"{where}.slab"), f"{where}.slab.axis", tuple(_AXES))
        end = _string(args.get("end", "min"), f"{where}.slab.end", ("min", "max"))
        t = _number(_require(args, "thickness", f"{where}.slab"), f"{where}.slab.thickness", minimum=0.0)
        coord = vertices[:, _AXES[axis]]
        return coord <= coord.min() + t if end == "min" else coord >= coord.max() - t
    raise SceneError(f"{where}: selector kind {_show(kind)}; allowed: box, sphere, slab")


# -- loading -----------------------------------------------------------------------------------


class _YamlLimit(Exception):
    """The document breaks a size limit while it is being composed."""


class _SceneLoader(yaml.SafeLoader):
    """yaml.safe_load, but with YAML 1.2 floats (PyYAML alone reads `1.0e8` as a string), and
    composition stopped as soon as the document has too many nodes or nests too deeply (before
    a large file is parsed to its end or the composer's recursion runs out)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._composed = 0
        self._depth = 0

    def compose_node(self, parent, index):
        self._composed += 1  # alias references count too
        if self._composed > MAX_YAML_NODES:
            raise _YamlLimit(f"more than {MAX_YAML_NODES} YAML nodes")
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _YamlLimit(f"YAML nested more than {MAX_YAML_DEPTH} levels deep")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_SceneLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _check_node_tree(root: yaml.Node, where: str) -> None:
    """SceneError unless the composed document, aliases expanded, nests at most MAX_YAML_DEPTH
    levels and holds at most MAX_YAML_NODES nodes. Shared (aliased) nodes are measured once, so
    a billion-laughs document is refused in time linear in its size, never expanded."""
    measured: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded node count, height)
    active: set[int] = set()

    def measure(node: yaml.Node, depth: int) -> tuple[int, int]:
        key = id(node)
        if key in measured:
            size, height = measured[key]
        elif key in active:
            raise SceneError(f"scene {where}: a YAML alias refers to a node that contains it (recursive alias)")
        else:
            if depth > MAX_YAML_DEPTH:
                raise SceneError(f"scene {where}: YAML nested more than {MAX_YAML_DEPTH} levels deep")
            active.add(key)
            if isinstance(node, yaml.SequenceNode):
                children = node.value
            elif isinstance(node, yaml.MappingNode):
                children = [item for pair in node.value for item in pair]
            else:
                children = []
            size, height = 1, 1
            for child in children:
                child_size, child_height = measure(child, depth + 1)
                size += child_size
                height = max(height, child_height + 1)
                if size > MAX_YAML_NODES:
                    break
            active.discard(key)
            measured[key] = size, height
        if size > MAX_YAML_NODES:
            raise SceneError(f"scene {where}: more than {MAX_YAML_NODES} YAML nodes once aliases are expanded "
                             "(a YAML alias bomb?)")
        if depth + height - 1 > MAX_YAML_DEPTH:
            raise SceneError(f"scene {where}: YAML nested more than {MAX_YAML_DEPTH} levels deep (aliases expanded)")
        return size, height

    measure(root, 1)


def _parse_yaml(raw: bytes, where: str):
    """The data of one YAML document, through `_SceneLoader` (a SafeLoader: no Python objects)."""
    loader = None
    try:
        loader = _SceneLoader(raw)  # the reader already checks the encoding and characters
        node = loader.get_single_node()
        if node is None:
            return None
        _check_node_tree(node, where)
        return loader.construct_document(node)
    except SceneError:
        raise
    except _YamlLimit as exc:
        raise SceneError(f"scene {where}: {exc}") from None
    except yaml.constructor.ConstructorError as exc:
        raise SceneError(f"scene {where} is not valid YAML (only plain data is allowed, no tags building objects): "
                         f"{exc}") from None
    except yaml.YAMLError as exc:
        raise SceneError(f"scene {where} is not valid YAML: {exc}") from None
    except RecursionError:
        raise SceneError(f"scene {where} is not valid YAML: nested more than {MAX_YAML_DEPTH} levels deep") from None
    except Exception as exc:  # a value the safe constructors reject otherwise (e.g. a bad !!timestamp)
        raise SceneError(f"scene {where} is not valid YAML: {type(exc).__name__}: {exc}") from None
    finally:
        if loader is not None:
            loader.dispose()


def _read_yaml(name_or_path) -> tuple[dict, Path]:
    path = Path(str(name_or_path))
    where = repr(str(name_or_path))
    if path.suffix in (".yaml", ".yml"):
        try:
            if not path.is_file():
                raise SceneError(f"scene file {str(path)!r} does not exist")
            size = path.stat().st_size
            if size > MAX_SCENE_BYTES:
                raise SceneError(f"scene file {str(path)!r} is {size} bytes; at most {MAX_SCENE_BYTES} are read")
            with open(path, "rb") as f:
                raw = f.read(MAX_SCENE_BYTES + 1)  # the file may have grown since stat
            base = path.resolve().parent
        except (OSError, RuntimeError, ValueError) as exc:
            raise SceneError(f"scene file {str(path)!r} could not be read: {exc}") from None
        if len(raw) > MAX_SCENE_BYTES:
            raise SceneError(f"scene file {str(path)!r} is larger than {MAX_SCENE_BYTES} bytes")
    else:
        if str(name_or_path) not in BUILTIN_SCENES:
            raise SceneError(f"unknown scene {str(name_or_path)!r}; built-in scenes: {', '.join(BUILTIN_SCENES)} (or a .yaml path)")
        res = resources.files("gfem_sim.scenes") / f"{name_or_path}.yaml"
        raw, base = res.read_bytes(), Path(str(res)).parent
    data = _parse_yaml(raw, where)
    if not isinstance(data, dict):
        raise SceneError(f"scene {where} must be a YAML mapping at the top level")
    return data, base


_SOLVER_FIELD_CHECKS = {
    "name": lambda v: _string(v, "solver.name", tuple(_SOLVER_OPTIONS)),
    "grid": lambda v: _string(v, "solver.grid"),
    "preset": lambda v: _string(v, "solver.preset", tuple(PRESETS)),
    "smoother": lambda v: _string(v, "solver.smoother", tuple(SMOOTHERS)),
    "coarse_solver": lambda v: _string(v, "solver.coarse_solver", tuple(COARSE_SOLVERS)),
    "clustering": lambda v: _string(v, "solver.clustering", CLUSTERINGS),
    "pre_sweeps": lambda v: _number(v, "solver.pre_sweeps", integer=True, minimum=0),
    "post_sweeps": lambda v: _number(v, "solver.post_sweeps", integer=True, minimum=0),
    "coarse_iterations": lambda v: _number(v, "solver.coarse_iterations", integer=True, minimum=1),
    "cycles": lambda v: _number(v, "solver.cycles", integer=True, minimum=1),
    "newton_iterations": lambda v: _number(v, "solver.newton_iterations", integer=True, minimum=1),
    "iterations": lambda v: _number(v, "solver.iterations", integer=True, minimum=1),
    "sweeps": lambda v: _number(v, "solver.sweeps", integer=True, minimum=1),
    "tol": lambda v: _number(v, "solver.tol", minimum=0.0),
    "substeps": lambda v: _number(v, "solver.substeps", integer=True, minimum=1),
    "accuracy": lambda v: _number(v, "solver.accuracy", positive=True),
    "budget_ms": lambda v: _number(v, "solver.budget_ms", positive=True),
    "calibration_steps": lambda v: _number(v, "solver.calibration_steps", integer=True, minimum=2, maximum=1000),
    "coarsen": lambda v: _boolean(v, "solver.coarsen"),
}


def _boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"{where} must be true or false, got {_show(value)}")
    return value


def _solver_spec(value) -> dict:
    solver = dict(_mapping(value, "solver"))
    solver_name = _SOLVER_FIELD_CHECKS["name"](solver.get("name", "multigrid"))
    _mapping(solver, "solver", _SOLVER_OPTIONS[solver_name] | {"name"})
    for key, value in solver.items():
        _SOLVER_FIELD_CHECKS[key](value)
    return solver


def load_scene(name_or_path, resolution=None) -> Scene:
    """Load a built-in scene by name or a scene YAML file; `resolution` overrides the file's.

    Raises SceneError (or MaterialError, for `material.*`; both GfemError) naming the field for
    anything missing, mistyped, out of range or outside the allowed folders.
    """
    data, base = _read_yaml(name_or_path)
    return _scene_from_data(data, base, resolution, Path(str(name_or_path)).stem)


def _scene_from_data(data: dict, base, resolution, default_name: str) -> Scene:
    _mapping(data, "scene", _TOP_KEYS)
    name = data.get("name", default_name)
    if isinstance(name, (int, float)) and not isinstance(name, bool):
        name = str(name)
    name = _string(name, "name")
    if "description" in data:
        _string(data["description"], "description")
    file_target = _resolution(data.get("resolution", "5k"))
    target = file_target if resolution is None else _resolution(resolution, "resolution (argument)")
    mesh_spec = _mapping(_require(data, "mesh", "scene"), "mesh")
    try:
        mesh = _build_mesh(mesh_spec, target, base)
    except SceneError:
        raise
    except GfemError as exc:
        raise SceneError(f"mesh: {exc}") from None

    mat = _mapping(_require(data, "material", "scene"), "material",
                   {"model", "youngs_modulus", "poisson_ratio", "density", "rayleigh_alpha", "rayleigh_beta", "tensile_strength",
                    "yield_strain", "hardening", "fracture_strain"})
    material = Material(**mat)

    fixed = data.get("fixed", [])
    if not isinstance(fixed, list):
        raise SceneError(f"fixed must be a list of region selectors, got {type(fixed).__name__}")
    constrained = np.zeros((mesh.node_count, 3), bool)
    for i, selector in enumerate(fixed):
        selector = dict(_mapping(selector, f"fixed[{i}]"))
        components = selector.pop("components", ["x", "y", "z"])
        if (not isinstance(components, list) or not components
                or not all(isinstance(c, str) and c in _AXES for c in components)):
            raise SceneError(f"fixed[{i}].components must be a non-empty list drawn from x, y, z, got {_show(components)}")
        nodes = select_nodes(mesh.vertices, selector, f"fixed[{i}]")
        for c in components:
            constrained[nodes, _AXES[c]] = True
    moving = data.get("moving", [])
    if not isinstance(moving, list):
        raise SceneError(f"moving must be a list of {{region: selector, velocity: [vx, vy, vz]}}, got {type(moving).__name__}")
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
    solver = _solver_spec(data.get("solver", {"name": "multigrid"}))
    metrics = data.get("metrics", [])
    if not isinstance(metrics, list) or not all(isinstance(m, str) and m in _METRICS for m in metrics):
        raise SceneError(f"metrics must be a list drawn from {sorted(_METRICS)}, got {_show(metrics)}")
    if constrained.all():
        raise SceneError("fixed/moving regions hold every node: nothing left to simulate")
    return Scene(name, mesh, material, constrained.all(axis=1), gravity, dt, steps, solver, list(metrics), target, data,
                 dict(mesh_spec), constrained=constrained, fixed_velocity=velocity if moving else None,
                 fracture_radius=radius, probes=probes, tools=tools, base=base)


def _tools(spec, mesh, material) -> list:
    """Scripted tools. stiffness: kappa [N/m^3] or "auto" = 100 E / h (h: mean edge length), which
    keeps the penetration two orders below the elastic deformation over one element."""
    from .contact import TOOL_SHAPES, Tool

    if not isinstance(spec, list):
        raise SceneError(f"tools must be a list, got {type(spec).__name__}")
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
            raise SceneError(f"{where}.orientation must be a quaternion [x, y, z, w], got {_show(orientation)}")
        shape = _string(t.get("shape", "sphere"), f"{where}.shape", tuple(TOOL_SHAPES))
        try:
            tool = Tool(shape=shape, radius=_number(_require(t, "radius", where), f"{where}.radius", positive=True),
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
        if not isinstance(name, str):
            raise SceneError(f"probes: probe names must be strings, got {_show(name)}")
        where = f"probes.{name}"
        p = _mapping(p, where, {"kind", "nodes", "a", "b", "axis"})
        kind = _string(_require(p, "kind", where), f"{where}.kind", ("force", "distance"))
        axis = _string(_require(p, "axis", where), f"{where}.axis", tuple(_AXES))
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
