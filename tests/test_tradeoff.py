"""The speed/accuracy chart (`gfem bench tradeoff`): the trajectory error is measured against a
reproducible reference, it falls as the multigrid converges further, the Pareto front is the
non-dominated set, and the outputs (JSON, CSV, PNG) carry every row. One tiny hanging sphere
(792 tets, 8 steps) and a tiny block keep the module near 20 s on a 2-core CPU."""

import csv
import json

import numpy as np
import pytest

from gfem_app.bench import tradeoff

RESOLUTION, STEPS = 700, 8
CONFIGS = ("direct", "mg", "mg_cycles4_newton3", "jacobi20")


@pytest.fixture(scope="module")
def rows(device):
    return tradeoff.bench_tradeoff("hanging_sphere", RESOLUTION, STEPS, CONFIGS, device="cpu", log=lambda m: None)


@pytest.fixture(scope="module")
def scenario(device):
    return tradeoff.build_scenario("hanging_sphere", RESOLUTION, device, STEPS)


def _row(rows, name):
    return next(r for r in rows if r["config"] == name)


def test_the_reference_reproduces_itself(scenario):
    """Two independent reference runs (fresh solvers, same initial state) agree to rounding:
    the error scale is measured against something reproducible. 1e-12: on the CPU both runs
    do the same float64 operations in the same order (measured 0); the bound leaves room for
    a different summation order only. The stored positions must be one copy per step (a view
    of the live state would make every step the last one)."""
    make = lambda: tradeoff.make_stepper(tradeoff.CONFIGS[tradeoff.REFERENCE], scenario)  # noqa: E731
    first, second = (tradeoff.run_trajectory(scenario, make()) for _ in range(2))
    assert first["failure"] is None and len(first["positions"]) == STEPS
    errors = tradeoff.trajectory_errors(second["positions"], first["positions"], scenario.model.mesh.vertices)
    assert errors.shape == (STEPS,) and errors.max() <= 1e-12
    moved = [float(np.abs(b - a).max()) for a, b in zip(first["positions"], first["positions"][1:])]
    assert min(moved) > 1e-5, f"consecutive stored steps must differ (the sphere is moving mm a step): {moved}"


def test_the_reference_row_has_zero_error_and_the_others_do_not(rows):
    ref = _row(rows, tradeoff.REFERENCE)
    assert rows[0] is ref and ref["traj_error_max"] == 0.0 and ref["metric_error"] == 0.0
    for r in rows[1:]:
        assert r["passed"] and r["traj_error_max"] > 0.0 and r["traj_error_mean"] <= r["traj_error_max"]


def test_a_more_converged_multigrid_has_a_smaller_trajectory_error(rows):
    """4 V-cycles and 3 Newton iterations per step against the paper's 1 and 1: measured 2.7x
    (max) and 5x (mean) smaller at this size, 4x at 5k tets (docs/tradeoff.md); asking for 2x
    leaves room for the mesh and machine, yet fails if extra cycles stopped reducing the error."""
    one, more = _row(rows, "mg"), _row(rows, "mg_cycles4_newton3")
    assert more["traj_error_max"] < 0.5 * one["traj_error_max"]
    assert more["traj_error_mean"] < 0.5 * one["traj_error_mean"]
    assert more["step_ms_median"] > one["step_ms_median"]  # 12 solves against 1: it costs more


def test_the_front_is_non_dominated_and_holds_the_fastest_and_most_accurate(rows):
    front = [r for r in rows if r["pareto"]]
    for a in front:
        for b in rows:
            assert not (b["step_ms_median"] <= a["step_ms_median"] and b["traj_error_max"] <= a["traj_error_max"]
                        and (b["step_ms_median"] < a["step_ms_median"] or b["traj_error_max"] < a["traj_error_max"]))
    assert min(rows, key=lambda r: r["step_ms_median"])["pareto"]
    assert min(rows, key=lambda r: r["traj_error_max"])["pareto"]


def test_a_dominated_point_is_left_off_the_front():
    """(time, error): (2, 2) is beaten by (1, 1) in both; the others each win somewhere. A tie in
    both is not domination; a failed run is never on the front."""
    pts = [(1.0, 1.0), (2.0, 2.0), (0.5, 3.0), (3.0, 0.5), (1.0, 1.0), (0.1, 0.1)]
    rows = [{"passed": True, "step_ms_median": t, "traj_error_max": e} for t, e in pts]
    rows[-1]["passed"] = False
    assert tradeoff.pareto_front(rows) == [0, 2, 3, 4]


def test_outputs_carry_every_row(rows, tmp_path):
    text = json.dumps(rows, allow_nan=False)  # JSON has no NaN: failures are None
    assert len(json.loads(text)) == len(CONFIGS)
    tradeoff.write_csv(rows, tmp_path / "t.csv")
    with open(tmp_path / "t.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["config"] for r in table] == list(CONFIGS)
    assert all(r["device"] and r["dt"] and r["steps"] == str(STEPS) for r in table)
    tradeoff.write_png(rows, tmp_path / "t.png")
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| MG 50/all (paper) |" in tradeoff.markdown_table(rows)


def test_explicit_runs_stably_at_the_outer_dt(scenario):
    """Symplectic Euler with `explicit_substeps` substeps (dt / substeps <= dt_crit / 2) stays
    finite and bounded over the run at the implicit solvers' dt."""
    stepper = tradeoff.make_stepper(tradeoff.CONFIGS["explicit"], scenario)
    assert stepper.substeps == tradeoff.explicit_substeps(scenario) > 1
    run = tradeoff.run_trajectory(scenario, stepper)
    assert run["failure"] is None and len(run["positions"]) == STEPS


def test_block_indentation_force_grows_with_depth_as_hertz(device):
    """The block's metric is the force on the pressing sphere: the reference's pushes the tool up
    (> 0), and pressing twice as deep takes more than twice the force (Hertz: 2^1.5 = 2.8;
    measured 2.3 on 600 tets, whose contact patch is a few nodes). [1.6, 4] fails for a force
    that does not grow with depth, a sign error or a depth script that does not reach its
    depth. The paper's one cycle is measured off the reference (error > 0)."""
    forces = {}
    for depth in (0.0015, 0.003):
        rows = tradeoff.bench_tradeoff("block", 600, 8, ("direct", "mg"), device="cpu", depth=depth, log=lambda m: None)
        assert rows[0]["metric_name"] == "contact_force" and rows[0]["tool_depth_m"] == depth
        forces[depth] = rows[0]["metric"]
        assert rows[1]["metric_error"] > 0.0
    assert forces[0.0015] > 0.0
    assert 1.6 < forces[0.003] / forces[0.0015] < 4.0, forces


def _vbd_or_skip():
    from gfem_app.bench.peers.newton_vbd import unavailable_reason

    reason = unavailable_reason()
    if reason:
        pytest.skip(f"newton VBD peer not available: {reason}")


def test_newton_vbd_converges_towards_the_reference(scenario):
    """VBD minimises the same backward-Euler incremental potential with the same energy (stable
    Neo-Hookean, same Lame parameters, masses, held nodes, gravity), so more iterations must
    bring it closer to our converged reference: measured 2.4 (5 iterations) against 0.003
    (200) at this size; 10x is asked (float32 and the slow convergence of Gauss-Seidel-like
    sweeps leave it well short of 0 either way). Held nodes stay put (float32 rounding of
    0.1 m: 1e-8 m)."""
    _vbd_or_skip()
    reference = tradeoff.run_trajectory(scenario, tradeoff.make_stepper(tradeoff.CONFIGS[tradeoff.REFERENCE], scenario))
    errors = {}
    for k in (5, 200):
        config = tradeoff.Config(f"vbd {k}", "newton_vbd", {"name": "newton_vbd", "iterations": k})
        run = tradeoff.run_trajectory(scenario, tradeoff.make_stepper(config, scenario))
        assert run["failure"] is None
        rest = scenario.model.mesh.vertices
        errors[k] = tradeoff.trajectory_errors(run["positions"], reference["positions"], rest).max()
        held = scenario.model.fixed_mask
        assert np.abs(run["positions"][-1][held] - rest[held]).max() < 1e-6
    assert errors[200] < errors[5] / 10.0, errors
