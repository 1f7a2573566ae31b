"""The `solver:` block of a scene: ONE table of every option, which solvers take it, how it is
checked and its default. Scenes, the CLI (`gfem run --solver`), the node's parameters and
`solver: auto` all read this table."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from gfem_sim.errors import SceneError
from gfem_sim.linalg.hierarchy import CLUSTERINGS
from gfem_sim.linalg.multigrid import COARSE_SOLVERS, PRESETS, MultigridOptions
from gfem_sim.linalg.smoothers import SMOOTHERS
from gfem_sim.scene import fields
from gfem_sim.solvers.registry import SOLVERS, make_solver

__all__ = ["OPTIONS", "PRESET_NEWTON", "SOLVER_NAMES", "Option", "defaults", "options_of", "solver_from_config", "solver_spec"]

SOLVER_NAMES = (*SOLVERS, "auto")
"""Every `solver.name`: the registered solvers and "auto" (chosen per scene by measurement)."""

_MG, _NEWTON = ("multigrid",), ("multigrid", "pcg", "jacobi", "direct")


@dataclass(frozen=True)
class Option:
    """One `solver.<key>`: the solvers that take it, its check (value, field name) -> value, and
    its default where the default is not the solver class's own."""

    solvers: tuple[str, ...]
    check: Callable
    default: object = None


def _integer(minimum, maximum=None):
    return lambda v, where: fields.number(v, where, integer=True, minimum=minimum, maximum=maximum)


OPTIONS = {
    "grid": Option(_MG, fields.string, "50/all"),
    "preset": Option(_MG, lambda v, where: fields.string(v, where, tuple(PRESETS)), "accurate"),
    "smoother": Option(_MG, lambda v, where: fields.string(v, where, tuple(SMOOTHERS))),
    "coarse_solver": Option(_MG, lambda v, where: fields.string(v, where, tuple(COARSE_SOLVERS))),
    "clustering": Option(_MG, lambda v, where: fields.string(v, where, CLUSTERINGS)),
    "pre_sweeps": Option(_MG, _integer(0)),
    "post_sweeps": Option(_MG, _integer(0)),
    "coarse_iterations": Option(_MG, _integer(1)),
    "cycles": Option(_MG, _integer(1)),
    # CG preconditioned by the V-cycle to this relative residual (preset pcg: 1e-6), capped.
    "tolerance": Option(_MG, lambda v, where: fields.number(v, where, positive=True, maximum=0.5)),
    "max_iterations": Option(_MG, _integer(1)),
    # The coarsest level keeps at most 1/coarsening of the unknowns below it (0: the grid's count).
    "coarsening": Option(_MG, lambda v, where: fields.number(v, where, minimum=0.0)),
    "newton_iterations": Option(_NEWTON, _integer(1)),
    # Newton stops once max |dv| dt <= newton_tol times the body's size (at most newton_iterations).
    "newton_tol": Option(_NEWTON, lambda v, where: fields.number(v, where, positive=True)),
    "iterations": Option(("pcg",), _integer(1)),
    "tol": Option(("pcg",), lambda v, where: fields.number(v, where, minimum=0.0)),
    "sweeps": Option(("jacobi",), _integer(1)),
    "substeps": Option(("explicit",), _integer(1)),
    "accuracy": Option(("auto",), lambda v, where: fields.number(v, where, positive=True), 0.05),
    "budget_ms": Option(("auto",), lambda v, where: fields.number(v, where, positive=True), 1.0e9),
    "calibration_steps": Option(("auto",), _integer(2, 1000), 10),
    "coarsen": Option(("auto",), fields.boolean, True),
}


#: Newton settings a multigrid preset brings; a scene's or the caller's own keys win. "accurate"
#: iterates Newton until max |dv| dt <= 1e-5 of the body's size, at most 10 times: contact is
#: nonlinear, and one iteration left the block press's force 100 % low (docs/tradeoff.md).
PRESET_NEWTON = {"accurate": {"newton_iterations": 10, "newton_tol": 1e-5}}


def options_of(name: str) -> set[str]:
    """The option keys solver `name` takes."""
    return {key for key, option in OPTIONS.items() if name in option.solvers}


def defaults(name: str) -> dict:
    """The table's defaults of solver `name`'s options (those not left to the solver class)."""
    return {key: o.default for key, o in OPTIONS.items() if name in o.solvers and o.default is not None}


def solver_spec(value) -> dict:
    """A scene's `solver:` mapping, checked key by key (SceneError naming the field)."""
    solver = dict(fields.mapping(value, "solver"))
    name = fields.string(solver.get("name", "multigrid"), "solver.name", SOLVER_NAMES)
    fields.mapping(solver, "solver", options_of(name) | {"name"})
    for key, value in solver.items():
        if key != "name":
            OPTIONS[key].check(value, f"solver.{key}")
    return solver


def solver_from_config(cfg: dict, model):
    """Build a solver from a scene's `solver:` mapping (any name but "auto")."""
    cfg = dict(cfg)
    name = cfg.pop("name", "multigrid")
    if name == "auto":
        raise SceneError("solver 'auto' is chosen per scene by measurement: build it with gfem_sim.auto.make_scene_solver")
    if name not in SOLVERS:
        raise SceneError(f"solver.name is {name!r}; allowed: {', '.join(SOLVERS)}")
    unknown = set(cfg) - options_of(name)
    if unknown:
        raise SceneError(f"solver: {sorted(unknown)} do not apply to solver {name!r}; it takes {sorted(options_of(name))}")
    if name == "multigrid":
        preset = cfg.pop("preset", OPTIONS["preset"].default)
        if preset not in PRESETS:
            raise SceneError(f"solver.preset is {preset!r}; allowed: {', '.join(PRESETS)}")
        grid = cfg.pop("grid", OPTIONS["grid"].default)
        extra = {**PRESET_NEWTON.get(preset, {}), **{k: cfg.pop(k) for k in ("newton_iterations", "newton_tol", "clustering") if k in cfg}}
        options = MultigridOptions(**{**PRESETS[preset].__dict__, **cfg})
        return make_solver("multigrid", model, grid=grid, options=options, **extra)
    return make_solver(name, model, **cfg)
