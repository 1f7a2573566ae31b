"""`gfem bench stability`: the stability map, every method over the stress cases.

Each stress case changes one thing on a common base: a 10 cm cube of soft tissue (stable
Neo-Hookean, E = 10 kPa, nu = 0.45, 1000 kg/m^3; 6^3 Kuhn cells, 1296 tets, 343 nodes) clamped on
its x = min face (a wall) and sagging under gravity from rest, stepped at dt = 10 ms (gfem_node's
`rate_hz` 100), 30 steps:

    baseline      nothing changed (the control column)
    large_dt      dt = 1/30 s (a video frame), 30 steps (1 s)
    stiff         steel-like: E = 200 GPa, nu = 0.3, 7850 kg/m^3
    nu_0.49       nearly incompressible: nu = 0.49
    inverted      4 interior nodes reflected through the opposite face of one of their tets
                  (24 tets start inverted); they must recover
    fast_tool     a 2 cm sphere, 1.5 cm below the top face, ploughs across it at 1 m/s (1 cm, 0.6
                  element, per step) and leaves after 15 steps; 25 steps
    broken_edges  25 % of the edges damaged at random (seeded)
    fragment      every edge crossing the plane x = 8 mm damaged: the outer third falls free
    free_stiff    no wall, E = 100 MPa, nu = 0.49, dt = 1/30 s, 10 steps: the whole body falls free

Methods (`METHODS`): the scenes' default (Galerkin multigrid, the "accurate" preset: MG-PCG to
1e-2, Newton to 1e-5 of the body's size), the paper's configuration (the "paper" preset, grid
50/all, 1 Newton iteration), the "vcycle" preset, the "pcg" preset (CG to 1e-6 preconditioned
by the V-cycle), the converged reference (Newton + direct
solve + line search), PCG at 10 iterations, Jacobi only (20 sweeps), all backward Euler; and
explicit symplectic Euler at the case's dt (1 substep: dt / dt_crit = 5.2 on the base, so it is
expected to fail everywhere) and with 10 substeps (1 ms, the haptic rate: 0.52 dt_crit on the
base), which shows which stresses break an explicit method that is stable on the base.

A run fails on (the first three checked after every step; the run stops at the first failure):
  non-finite   a NaN or inf position or velocity, or the solver raising an error;
  speed        a node faster than 50 m/s: passing runs stay below 3.2 m/s here (the tool moves
               at 1 m/s, the fragment falls at g t = 2.9 m/s), so this is a blow-up, not motion
               (the same threshold as Simulation's divergence check);
  energy       the energy created exceeds the case's energy budget B (`energy_budget`):
               excess(t) = E(t) - E(0) - W_tool(t) > B, E = kinetic + elastic + contact +
               gravitational potential, W_tool the work of the tool's moves. The continuous
               system conserves E + W (no damping, frictionless contact), backward Euler only
               dissipates and a stable symplectic Euler oscillates about it, so excess <= 0 up
               to solver inexactness; "energy ratio" in the output is max excess / B (< 0:
               dissipated). Put otherwise: the body holds more than twice what the case ever
               put in;
  inverted     intact tets (no damaged edge) with det F <= 0 at the end of the run. A tet with a
               broken edge has lost stiffness (graph-based FEM's zeta energy is blind to
               reflection), so it may fold legitimately and is not counted;
  free_fall    (fragment and free_stiff) the free piece's mean drop differs from the free fall
               of the time integrator by more than 1 % (FREE_FALL_TOLERANCE): backward and
               symplectic Euler both fall (n + 1) / n g t^2 / 2 in n steps (substeps for the
               explicit one), exactly, so a solver
               that holds a free body back (a linear solve that does not converge its rigid
               translation) fails, though nothing blew up.

Measured per run: max speed, energy ratio, inverted tets (and min det F) at the start and end,
volume change (of the intact tets), fragment drop over g t^2 / 2 (fragment case; both Euler schemes fall
(n + 1) / n times that in n steps), wall time.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import time

import numpy as np
import warp as wp

from gfem_app.bench.common import add_output_arguments, compute_quietly, device_name, log, write_outputs
from gfem_sim import trajectory
from gfem_sim.device import init
from gfem_sim.fem.contact import Tool
from gfem_sim.fem.material import Material
from gfem_sim.kernels import prepare_kernels
import gfem_sim.mesh as meshes
from gfem_sim.metrics import volume
from gfem_sim.model import build_model
from gfem_sim.scene.solver_options import solver_from_config
from gfem_sim.solvers.explicit import critical_time_step, SolverExplicit
from gfem_sim.state import Control, State
from gfem_sim.trajectory import SOLVER_FAILURES

__all__ = ["CASES", "DEFAULT_METHOD", "METHODS", "add_parser", "bench_stability", "build_case", "energy_budget",
           "inverted_tets", "main", "markdown_table", "run_case", "write_png"]

DEFAULT_METHOD = "multigrid_accurate"
"""The scenes' default solver (preset accurate)."""
METHODS = {
    "multigrid_accurate": {"name": "multigrid", "grid": "50/all", "preset": "accurate"},
    "multigrid": {"name": "multigrid", "grid": "50/all", "preset": "paper", "newton_iterations": 1},
    "multigrid_vcycle": {"name": "multigrid", "grid": "50/all", "preset": "vcycle", "newton_iterations": 1},
    "multigrid_pcg": {"name": "multigrid", "grid": "50/all", "preset": "pcg", "newton_iterations": 1},
    "direct": {"name": "direct"},
    "pcg": {"name": "pcg", "iterations": 10, "newton_iterations": 1},
    "jacobi": {"name": "jacobi", "sweeps": 20, "newton_iterations": 1},
    "explicit": {"name": "explicit", "substeps": 1},
    "explicit_x10": {"name": "explicit", "substeps": 10},
}
"""Method name -> solver configuration (a scene's `solver:` mapping)."""

FREE_FALL_TOLERANCE = 0.01
"""Relative deviation from the integrator's free fall that fails a run (the fragment cases)."""

MAX_SPEED = trajectory.MAX_SPEED
"""[m/s] a node faster than this has blown up (see the module docstring)."""

BASE_MATERIAL = {"model": "neohookean", "youngs_modulus": 1.0e4, "poisson_ratio": 0.45, "density": 1000.0}
STEEL = {"youngs_modulus": 2.0e11, "poisson_ratio": 0.3, "density": 7850.0}


@dataclass(frozen=True)
class StressCase:
    """One column of the map: the base block with one thing changed."""

    name: str
    stress: str
    """What is stressed, in words."""
    headline: str
    """The measured quantity shown in the map's cell."""
    dt: float = 0.01
    steps: int = 30
    material: dict = field(default_factory=dict)
    """Overrides of BASE_MATERIAL."""
    inverted_nodes: int = 0
    tool_speed: float = 0.0
    """[m/s] along +y; 0: no tool."""
    broken_fraction: float = 0.0
    cut_x: float | None = None
    """[m] damage every edge crossing the plane x = cut_x."""
    clamped: bool = True
    """False: no wall, the whole body is the free piece."""


CASES = {c.name: c for c in (
    StressCase("baseline", "nothing changed (control)", "energy"),
    StressCase("large_dt", "dt = 1/30 s", "energy", dt=1.0 / 30.0),
    StressCase("stiff", "steel-like E = 200 GPa", "energy", material=STEEL),
    StressCase("nu_0.49", "nu = 0.49", "volume", material={"poisson_ratio": 0.49}),
    StressCase("inverted", "4 nodes flipped: tets start inverted", "inverted", inverted_nodes=4),
    StressCase("fast_tool", "sphere ploughing at 1 m/s", "speed", steps=25, tool_speed=1.0),
    StressCase("broken_edges", "25 % of edges broken", "energy", broken_fraction=0.25),
    StressCase("fragment", "outer third cut off, falls", "drop", cut_x=0.008),
    StressCase("free_stiff", "unclamped, E = 100 MPa, nu = 0.49, dt = 1/30 s", "drop", dt=1.0 / 30.0, steps=10,
               material={"youngs_modulus": 1.0e8, "poisson_ratio": 0.49}, clamped=False),
)}
"""The stress cases, in map order."""


# -- building a case --------------------------------------------------------------------------


@dataclass
class CaseSetup:
    """A case ready to run: the model, the initial state, the tool script, the fragment."""

    case: StressCase
    model: object
    initial: object
    tool: object = None
    """contact.Tool at t = 0, moving at case.tool_speed along +y."""
    fragment: np.ndarray | None = None
    """Nodes of the cut-off piece (fragment case)."""
    inverted_start: int = 0


def base_mesh():
    """The 10 cm cube, top face at z = 0, 6^3 Kuhn cells (1296 tets, 343 nodes)."""
    return meshes.box((0.1, 0.1, 0.1), (6, 6, 6), (-0.05, -0.05, -0.1))


def build_case(case: StressCase, device) -> CaseSetup:
    """The model and initial state of `case` on `device`."""
    mesh = base_mesh()
    material = Material(**{**BASE_MATERIAL, **case.material})
    wall = mesh.vertices[:, 0] <= mesh.bounds[0, 0] + 1e-9
    if not case.clamped:
        wall[:] = False
    model = build_model(mesh, material, wall, (0.0, 0.0, -9.81), device=device)
    rng = np.random.default_rng(0)
    positions = mesh.vertices.copy()
    if case.inverted_nodes:
        positions = _flip_nodes(mesh, wall, case.inverted_nodes, rng)
    initial = State(model, positions=positions)
    damage = np.zeros(model.edge_count, np.int32)
    if case.broken_fraction:
        damage[rng.random(model.edge_count) < case.broken_fraction] = 1
    fragment = None
    if case.cut_x is not None:
        x = mesh.vertices[mesh.edges, 0]
        damage[(x.min(axis=1) < case.cut_x) & (x.max(axis=1) > case.cut_x)] = 1
        fragment = mesh.vertices[:, 0] > case.cut_x
    if damage.any():
        initial.damage.assign(damage)
        initial.damage_version += 1  # as a cut does: the multigrid re-splits its handles
    if not case.clamped:
        fragment = np.ones(model.node_count, bool)
    setup = CaseSetup(case, model, initial, fragment=fragment)
    setup.inverted_start = inverted_tets(mesh, positions, damage)[0]
    if case.tool_speed:
        setup.tool = _plough_tool(mesh, material)
    return setup


def _flip_nodes(mesh, held, count, rng) -> np.ndarray:
    """Positions with `count` interior nodes reflected through the face opposite them in one of
    their tets (that tet, and some neighbours, inverted). Nodes at least two cells apart."""
    X = mesh.vertices.copy()
    interior = np.setdiff1d(np.flatnonzero(~held), mesh.boundary_nodes)
    chosen = []
    for i in rng.permutation(interior):
        if all(np.linalg.norm(X[i] - X[j]) > 0.035 for j in chosen):
            chosen.append(i)
        if len(chosen) == count:
            break
    for i in chosen:
        tet = mesh.tets[np.flatnonzero((mesh.tets == i).any(axis=1))[0]]
        a, b, c = X[tet[tet != i]]
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        X[i] -= 2.0 * np.dot(X[i] - a, n) * n
    return X


def _plough_tool(mesh, material):
    """A 2 cm sphere 1.5 cm below the top face at x = 0, 5 mm outside the y = min face; its
    penalty stiffness as a scene's "auto": kappa = 100 E / h (h the mean edge length)."""
    X, edges = mesh.vertices, mesh.edges
    h = float(np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1).mean())
    radius = 0.02
    lo, hi = mesh.bounds
    return Tool("sphere", radius, stiffness=100.0 * material.youngs_modulus / h,
                position=np.array([0.0, lo[1] - radius - 0.005, hi[2] + radius - 0.015]))


# -- measuring --------------------------------------------------------------------------------


def inverted_tets(mesh, positions: np.ndarray, damage: np.ndarray) -> tuple[int, float]:
    """(count of intact tets with det F <= 0, min det F over intact tets) at `positions`;
    intact: no damaged edge (see the module docstring)."""
    x = positions[mesh.tets]
    d = x[:, 1:] - x[:, :1]
    det_f = np.einsum("ij,ij->i", d[:, 0], np.cross(d[:, 1], d[:, 2])) / 6.0 / mesh.volumes
    intact = ~(np.asarray(damage) != 0)[mesh.tet_edges].any(axis=1)
    if not intact.any():
        return 0, float("nan")
    det_f = det_f[intact]
    return int(np.count_nonzero(~(det_f > 0.0))), float(np.min(det_f))


def energy_budget(model, start: dict, tool_work: float) -> float:
    """B [J]: everything the case puts in, plus the work gravity can do on it.

    B = kinetic + elastic (+ contact) energy at the start + the tool's work so far (if positive)
    + M |g| delta, delta = rho |g| L^2 / E the sag of a body of size L under its own weight: the
    order of the potential energy gravity converts in a clamped body. (A falling fragment
    converts more, but that is in E(t) as well: gravity's potential is part of E.) Measured
    (docs/stability.md): every backward-Euler run dissipates (max excess / B < 0), explicit runs
    within their CFL limit reach +0.007 (symplectic Euler's energy oscillation), and the runs
    this test stopped were at 170 to 8e10 B in the step it caught them (steps 1 to 3; energy
    grows geometrically once a run diverges). The one slower divergence (explicit, 10 substeps,
    on the inverted case) had climbed to 0.85 B when the speed limit stopped it.
    """
    mat = model.material
    g = float(np.linalg.norm(model.gravity))
    lo, hi = model.mesh.bounds
    size = float(np.max(hi - lo))
    sag = mat.density * g * size * size / mat.youngs_modulus
    return start["kinetic"] + start["elastic"] + max(tool_work, 0.0) + float(model.mass_host.sum()) * g * sag + 1e-12


def _total(terms: dict) -> float:
    return terms["kinetic"] + terms["elastic"] + terms["gravity"]


# -- running ----------------------------------------------------------------------------------


def run_case(setup: CaseSetup, method, steps: int | None = None) -> dict:
    """Run `method` (a METHODS key, or a solver object) on a built case; returns its row."""
    case, model = setup.case, setup.model
    steps = case.steps if steps is None else steps
    t0 = time.perf_counter()
    solver = solver_from_config(METHODS[method], model) if isinstance(method, str) else method
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run = _march(setup, solver, steps)
    wall_s = time.perf_counter() - t0
    failure, k = run["failure"], run["steps_done"]
    finished = failure is None
    x, damage = run["state"].positions.numpy(), run["state"].damage.numpy()
    inverted, min_det = inverted_tets(model.mesh, x, damage) if finished else (None, None)
    if finished and inverted:
        failure = "inverted"
    drop = _fragment_drop(setup, x, k * case.dt) if finished and setup.fragment is not None and k else None
    n = k * (getattr(solver, "substeps", None) or 1)  # time steps taken: an explicit substep is one
    free_fall = (n + 1) / n if k else None
    if failure is None and drop is not None and abs(drop / free_fall - 1.0) > FREE_FALL_TOLERANCE:
        failure = "free_fall"
    return _finite_or_none({
        "method": method if isinstance(method, str) else getattr(solver, "name", "custom"),
        "case": case.name,
        "passed": failure is None,
        "failure": failure,
        "failed_step": None if finished else k,
        "steps": steps,
        "dt": case.dt,
        "dt_over_dt_crit": case.dt / critical_time_step(model.mesh, model.material),
        "substeps": getattr(solver, "substeps", None),
        "tet_count": model.tet_count,
        "max_speed_m_s": run["max_speed"],
        "energy_ratio": run["energy_ratio"],
        "inverted_start": setup.inverted_start,
        "inverted_end": inverted,
        "min_det_f_end": min_det,
        "volume_change": _volume_change(model.mesh, x, damage) if finished else None,
        "fragment_drop_ratio": drop,
        "free_fall_ratio": None if drop is None else free_fall,
        "solver_setup_s": setup_s,
        "wall_s": wall_s,
        "ms_per_step": 1e3 * wall_s / max(k, 1),
    })


def _tools_at(setup: CaseSetup, t: float) -> list:
    """The case's tool at time t [s] (none without one)."""
    if setup.tool is None:
        return []
    return [replace(setup.tool, position=setup.tool.position + np.array([0.0, setup.case.tool_speed * t, 0.0]))]


def _march(setup: CaseSetup, solver, steps: int) -> dict:
    """Step `solver` from the case's initial state, checking the per-step criteria (non-finite,
    speed, energy) after every step and stopping at the first failure. Returns {"state" (the
    last state reached), "steps_done", "failure" (None or its name), "max_speed" [m/s],
    "energy_ratio" (max excess / budget)}."""
    case, model = setup.case, setup.model
    meter = SolverExplicit(model, use_graph=False)  # the same energy for every method
    a, b, control = State(model), State(model), Control(model)
    a.assign(setup.initial)
    control.set_tools(_tools_at(setup, 0.0))
    start = meter.energy_terms(a, control)
    e0 = e_prev = _total(start)
    work = work_max = speed = 0.0
    ratio, failure, k = -np.inf, None, 0
    with np.errstate(all="ignore"):
        for k in range(1, steps + 1):
            control.set_tools(_tools_at(setup, k * case.dt))  # end-of-step pose (backward Euler's convention)
            if setup.tool is not None:
                # The tool's work: the energy its jump to the new pose adds with the tissue still
                # at x_k (the step then moves the tissue with the tool held there).
                work += _total(meter.energy_terms(a, control)) - e_prev
                work_max = max(work_max, work)
            try:
                solver.step(a, b, control, case.dt)
                wp.synchronize_device(model.device)
            except SOLVER_FAILURES as exc:
                failure = f"raised {type(exc).__name__}"
                break
            a, b = b, a
            x, v = a.numpy()
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
                failure = "non-finite"
                break
            speed = max(speed, float(np.sqrt((v * v).sum(axis=1).max())))
            e_prev = _total(meter.energy_terms(a, control))
            ratio = max(ratio, (e_prev - e0 - work) / energy_budget(model, start, work_max))
            if speed > MAX_SPEED:
                failure = "speed"
            elif not ratio <= 1.0:
                failure = "energy"
            if failure:
                break
    return {"state": a, "steps_done": k, "failure": failure, "max_speed": speed,
            "energy_ratio": float(ratio) if np.isfinite(ratio) else None}


def _finite_or_none(row: dict) -> dict:
    """Non-finite floats as None: the rows go to JSON, which has no NaN."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def _volume_change(mesh, x, damage) -> float:
    """(V - V0) / V0 of the intact tets: a tet with a broken edge may stretch across a crack (the
    fragment case) or collapse, and is no part of the body's volume."""
    intact = mesh.tets[~(np.asarray(damage) != 0)[mesh.tet_edges].any(axis=1)]
    v0 = volume(intact, mesh.vertices)
    return (volume(intact, x) - v0) / v0


def _fragment_drop(setup, x, t) -> float:
    """The fragment's mean drop over g t^2 / 2 (free fall; both Euler schemes give (n+1)/n)."""
    g = float(np.linalg.norm(setup.model.gravity))
    rest = setup.model.mesh.vertices[setup.fragment, 2]
    return float((rest - x[setup.fragment, 2]).mean() / (0.5 * g * t * t))


def bench_stability(methods=None, cases=None, device=None, log=print) -> list[dict]:
    """Every method over every case (both lists of names; None: all). Returns one row each."""
    dev = init(device)
    prepare_kernels(dev)
    methods = list(METHODS) if methods is None else list(methods)
    cases = list(CASES) if cases is None else list(cases)
    for name in methods:
        if name not in METHODS:
            raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}")
    rows = []
    for case_name in cases:
        if case_name not in CASES:
            raise ValueError(f"unknown case {case_name!r}; allowed: {', '.join(CASES)}")
        setup = build_case(CASES[case_name], dev)
        for method in methods:
            row = run_case(setup, method)
            row["device"] = device_name(dev)
            rows.append(row)
            log(f"[gfem] {case_name:13s} {method:17s} {'pass' if row['passed'] else 'FAIL':4s} {cell_text(row)[1]:<24s} "
                f"{row['wall_s']:.1f} s")
    return rows


# -- reporting --------------------------------------------------------------------------------


def _quantity(row: dict) -> str:
    """The case's headline quantity of a run that finished."""
    headline = CASES[row["case"]].headline if row["case"] in CASES else "energy"
    if headline == "volume":
        return f"dV {100 * row['volume_change']:+.2f} %"
    if headline == "inverted":
        return f"inverted {row['inverted_start']} -> {row['inverted_end']}"
    if headline == "speed":
        return f"v max {row['max_speed_m_s']:.2f} m/s"
    if headline == "drop":
        return f"drop {row['fragment_drop_ratio']:.3f} x g t^2/2"
    return f"energy ratio {row['energy_ratio']:+.3f}"


def cell_text(row: dict) -> tuple[str, str]:
    """(PASS / FAIL, the measured quantity) of a row, for tables and the PNG."""
    if row["passed"]:
        return "PASS", _quantity(row)
    failure, step = row["failure"], row["failed_step"]
    if failure == "inverted":
        return "FAIL", f"{row['inverted_end']} inverted at end"
    # None: the quantity overflowed (JSON has no inf or NaN)
    if failure == "speed":
        speed = row["max_speed_m_s"]
        return "FAIL", f"v {'overflow' if speed is None else f'{speed:.2g} m/s'}, step {step}"
    if failure == "free_fall":
        return "FAIL", f"drop {row['fragment_drop_ratio']:.3f} of {row['free_fall_ratio']:.3f} x g t^2/2"
    if failure == "energy":
        ratio = row["energy_ratio"]
        return "FAIL", f"energy {'overflow' if ratio is None else f'x{ratio:.2g}'}, step {step}"
    return "FAIL", f"{failure}, step {step}"


def _grid(rows):
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    table = {(r["method"], r["case"]): r for r in rows}
    return methods, cases, table


def markdown_table(rows) -> str:
    methods, cases, table = _grid(rows)
    lines = ["| method | " + " | ".join(cases) + " |", "|---" * (len(cases) + 1) + "|"]
    for m in methods:
        cells = []
        for c in cases:
            r = table.get((m, c))
            if r is None:
                cells.append("-")
                continue
            verdict, quantity = cell_text(r)
            cells.append(f"{'pass' if r['passed'] else '**FAIL**'}: {quantity}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_png(rows, path) -> None:
    """The map as a PNG: methods x cases, green pass / red fail, the measured quantity in each cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    methods, cases, table = _grid(rows)
    fig, ax = plt.subplots(figsize=(1.2 + 1.9 * len(cases), 0.9 + 0.75 * len(methods)))
    for i, m in enumerate(methods):
        for j, c in enumerate(cases):
            r = table.get((m, c))
            colour = "#dddddd" if r is None else ("#8fd18f" if r["passed"] else "#e88a8a")
            ax.add_patch(Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white", linewidth=2))
            if r is not None:
                verdict, quantity = cell_text(r)
                ax.text(j + 0.5, i + 0.36, verdict, ha="center", va="center", fontsize=9, weight="bold")
                ax.text(j + 0.5, i + 0.66, quantity, ha="center", va="center", fontsize=6.5)
    ax.set_xlim(0, len(cases))
    ax.set_ylim(len(methods), 0)
    ax.set_xticks(np.arange(len(cases)) + 0.5)
    ax.set_xticklabels([f"{c}\n({CASES[c].stress})" if c in CASES else c for c in cases], fontsize=7)
    ax.xaxis.tick_top()
    ax.set_yticks(np.arange(len(methods)) + 0.5)
    ax.set_yticklabels(methods, fontsize=9)
    ax.tick_params(length=0)
    for side in ax.spines.values():
        side.set_visible(False)
    device = rows[0].get("device", "") if rows else ""
    ax.set_xlabel(f"stability map: {rows[0]['tet_count'] if rows else 0} tets, dt = 10 ms unless stated; {device}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# -- command line -----------------------------------------------------------------------------


def add_parser(bsub) -> None:
    s = bsub.add_parser("stability", help="stability map: every method over the stress cases (pass/fail table, PNG)")
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    s.add_argument("--methods", default=",".join(METHODS), help="comma separated, from: " + ", ".join(METHODS))
    s.add_argument("--cases", default=",".join(CASES), help="comma separated, from: " + ", ".join(CASES))
    add_output_arguments(s, csv=True, png="map")


def main(args) -> int:
    rows = compute_quietly(lambda: bench_stability(args.methods.split(","), args.cases.split(","), args.device, log))
    return write_outputs(args, rows, markdown_table(rows), png=write_png)
