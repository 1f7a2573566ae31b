"""`solver: auto`: the cheapest model that meets a scene's accuracy target in its time budget.

    solver: {name: auto, accuracy: 0.05, budget_ms: 50}     # in a scene file

What is cheapest is measured, not guessed. Calibration (`choose`): the scene is stepped from rest
for `calibration_steps` steps with the converged reference (Newton + direct solves) on the
scene's own mesh, and with every candidate: multigrid configurations from the paper's single
cycle to four cycles with three Newton iterations, and the reference itself, each on the scene's
mesh and, with `coarsen`, on sim meshes of 1/8, 1/4 and 1/2 as many tets. A coarse sim mesh
carries the full-resolution geometry embedded in it (`gfem_sim.embedding`), so its error is
measured where the user sees it: at the full mesh's nodes,

    error = max_k max_i |x_k,i - x_ref_k,i| / max_k max_i |x_ref_k,i - X_i|

(relative displacement error over the trajectory, `trajectory.trajectory_errors` with scale
"run"). The choice is the fastest (median step time on this device) with error <= accuracy and
time <= budget_ms; if none meets both, the most accurate within the budget (or, with none within
it, the fastest), reported as not meeting the target. The report says what was measured and why
the choice won.

Coarsening is offered only for bodies that cannot break (no tensile strength, no ductile
fracture) and only where the caller can use an embedded geometry (`gfem run`); the node keeps
its mesh (cut lines may arrive at any time, and cuts act on the sim mesh's edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np

from gfem_sim.embedding import embedding
from gfem_sim.errors import SceneError
from gfem_sim.scene.solver_options import defaults, options_of, solver_from_config
from gfem_sim.trajectory import CONFIGS, REFERENCE, make_solver, run_trajectory, Scenario, trajectory_errors

__all__ = ["CANDIDATES", "AutoChoice", "choose", "make_scene_solver", "options"]

"""Defaults of the `solver: {name: auto}` options (no budget: the accuracy target alone)."""

CANDIDATES = ("mg", "mg_newton2", "mg_cycles2", "mg_cycles4", "mg_cycles4_cholesky", "mg_cycles4_newton3", "pcg50",
              "pcg50_newton3", "direct")
"""`bench_tradeoff.CONFIGS` names tried on every candidate mesh, roughly cheapest first."""

COARSENING = (0.125, 0.25, 0.5)
"""Sim-mesh sizes tried below the scene's own, as fractions of its tet count."""


@dataclass
class AutoChoice:
    """What `choose` picked: a scene to simulate (the scene itself or a coarser sim mesh of it), a
    solver mapping for it, and the measurements behind the choice."""

    scene: object
    solver: dict
    met: bool
    """Whether the choice meets both the accuracy target and the time budget."""
    reason: str
    measured: list = field(default_factory=list)
    """One row per candidate: resolution, tets, config, error, step_ms, meets."""
    embedding: object = None
    """(full nodes x sim nodes) sparse map from the sim mesh to the scene's own nodes (None: the
    same mesh)."""
    calibration_s: float = 0.0

    def report(self) -> dict:
        best = next(r for r in self.measured if r["chosen"])
        return {"chosen": {k: best[k] for k in ("config", "tets", "error", "step_ms")}, "solver": self.solver, "met": self.met,
                "reason": self.reason, "calibration_s": round(self.calibration_s, 2), "candidates": self.measured}


def options(cfg: dict) -> dict:
    """The auto options of a scene's solver mapping, defaults filled in (scene/solver_options.py)."""
    allowed = options_of("auto")
    unknown = set(cfg) - allowed - {"name"}
    if unknown:
        raise SceneError(f"solver: {sorted(unknown)} do not apply to solver 'auto'; it takes {sorted(allowed)}")
    return {**defaults("auto"), **{k: v for k, v in cfg.items() if k != "name"}}


def make_scene_solver(scene, model, **overrides):
    """`scene.make_solver(model, **overrides)`, except that `solver: auto` is measured first, on
    this model's device and mesh (no coarser sim mesh: the caller holds this model); the solver
    then carries the choice as `auto_report`. `gfem run` also tries coarser sim meshes (`choose`)."""
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides.get("name", scene.solver.get("name")) != "auto" or scene.solver.get("name") != "auto":
        return scene.make_solver(model, **overrides)
    choice = choose(scene, model.device, coarsen=False)
    cfg = {**choice.solver, **{k: v for k, v in overrides.items() if k != "name"}}
    solver = solver_from_config(cfg, model)
    solver.auto_report = choice.report()
    return solver


def choose(scene, device, coarsen: bool | None = None, log=None) -> AutoChoice:
    """Measure the candidates on `scene` (see the module docstring) and pick one."""
    opts = options(scene.solver)
    coarsen = bool(opts["coarsen"]) if coarsen is None else bool(coarsen) and bool(opts["coarsen"])
    breakable = scene.material.tensile_strength is not None or scene.material.fracture_strain is not None
    steps = int(opts["calibration_steps"])
    t0 = time.perf_counter()
    say = log or (lambda m: None)

    full = _scenario(scene, device, steps)
    ref = run_trajectory(full, make_solver(CONFIGS[REFERENCE], full))
    if ref["failure"]:
        raise SceneError(f"solver auto: the reference solve of scene {scene.name!r} failed ({ref['failure']})")
    rest = scene.mesh.vertices
    meshes = [(scene.resolution, scene, None, full)]
    if coarsen and not breakable:
        for fraction in COARSENING:
            target = max(200, int(fraction * scene.resolution))
            coarse = scene.at_resolution(target)
            if coarse.mesh.tet_count >= scene.mesh.tet_count:
                continue
            meshes.insert(-1, (target, coarse, embedding(coarse.mesh, rest), _scenario(coarse, device, steps)))
    rows, runs = [], []
    for target, sim_scene, embed, scenario in meshes:
        for name in CANDIDATES:
            run = run_trajectory(scenario, make_solver(CONFIGS[name], scenario))
            if run["failure"] or len(run["positions"]) < steps:
                error = np.inf
            else:
                positions = run["positions"] if embed is None else [embed @ x for x in run["positions"]]
                error = float(trajectory_errors(positions, ref["positions"], rest, scale="run").max())
            step_ms = float(np.median(run["times_ms"])) if run["times_ms"] else np.inf
            rows.append({"resolution": target, "tets": sim_scene.mesh.tet_count, "config": name,
                         "solver": dict(CONFIGS[name].solver), "error": error, "step_ms": step_ms,
                         "meets": bool(error <= opts["accuracy"] and step_ms <= opts["budget_ms"]), "chosen": False})
            runs.append((sim_scene, embed))
            say(f"auto: {sim_scene.mesh.tet_count} tets, {name}: error {error:.3g}, {step_ms:.2f} ms/step")
    k, met, reason = _pick(rows, opts)
    rows[k]["chosen"] = True
    sim_scene, embed = runs[k]
    return AutoChoice(sim_scene, rows[k]["solver"], met, reason, rows, embed, time.perf_counter() - t0)


def _scenario(scene, device, steps):
    """`scene` from rest under its own loads (gravity, moving clamps, scripted tools)."""
    return Scenario(scene, scene.build_model(device=device), scene.dt, steps, "volume_change")


def _pick(rows, opts) -> tuple[int, bool, str]:
    accuracy, budget = opts["accuracy"], opts["budget_ms"]
    meets = [i for i, r in enumerate(rows) if r["meets"]]
    if meets:
        k = min(meets, key=lambda i: rows[i]["step_ms"])
        r = rows[k]
        return k, True, (f"fastest of {len(meets)} candidates with error <= {accuracy:g} within {budget:g} ms: "
                         f"{r['config']} on {r['tets']} tets, error {r['error']:.3g}, {r['step_ms']:.2f} ms/step")
    within = [i for i, r in enumerate(rows) if r["step_ms"] <= budget and np.isfinite(r["error"])]
    if within:
        k = min(within, key=lambda i: rows[i]["error"])
        return k, False, (f"no candidate meets error <= {accuracy:g} within {budget:g} ms; the most accurate within the budget: "
                          f"{rows[k]['config']} on {rows[k]['tets']} tets, error {rows[k]['error']:.3g}")
    k = min(range(len(rows)), key=lambda i: rows[i]["step_ms"])
    return k, False, f"no candidate runs within {budget:g} ms; the fastest: {rows[k]['config']} ({rows[k]['step_ms']:.2f} ms/step)"
