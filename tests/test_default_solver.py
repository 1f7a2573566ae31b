"""The scenes' default solver (multigrid preset `accurate`: CG preconditioned by the symmetric
V-cycle to 1e-2, Newton until max |dv| dt <= 1e-5 of the body's size, at most 10 iterations)
against the converged solve (Newton + direct LU) of the same run: issue 16's accuracy targets.
Small meshes (2k tets): the targets are about how far the default is from the converged discrete
solution, which the mesh size does not decide; the 5k and GPU figures are in docs/tradeoff.md."""

import numpy as np
import pytest

from gfem_app.bench.tradeoff import scene_metric
from gfem_sim.linalg.mg_pcg import MultigridPCG
from gfem_sim.scene import load_scene
from gfem_sim.solvers.implicit import SolverDirect
from gfem_sim.trajectory import build_scenario, run_trajectory

TETS, STEPS = 2000, 20


def _default_and_reference(scene_name, device):
    scenario = build_scenario(scene_name, TETS, device, STEPS)
    default = scenario.scene.make_solver(scenario.model)
    reference = SolverDirect(scenario.model)
    runs = {}
    for name, solver in (("default", default), ("reference", reference)):
        run = run_trajectory(scenario, solver)
        assert run["failure"] is None, (name, run["failure"])
        runs[name] = scene_metric(scenario, solver, run["state"], run["control"])
    return scenario, default, runs


def test_the_scenes_default_is_the_accurate_preset():
    for name in ("block", "cantilever", "hanging_sphere", "ball"):
        scene = load_scene(name, resolution=500)
        solver = scene.make_solver(scene.build_model())
        assert isinstance(solver.linear, MultigridPCG), name
        assert solver.linear.multigrid.options.tolerance == pytest.approx(1e-2)
        assert (solver.newton_iterations, solver.newton_tol) == (10, 1e-5)
    # The paper's cycle stays, exactly, for comparison; a scene's own Newton settings win.
    scene = load_scene("block", resolution=500)
    paper = scene.make_solver(scene.build_model(), preset="paper")
    assert not isinstance(paper.linear, MultigridPCG) and (paper.newton_iterations, paper.newton_tol) == (1, None)
    capped = scene.make_solver(scene.build_model(), newton_iterations=3)
    assert (capped.newton_iterations, capped.newton_tol) == (3, 1e-5)


def test_block_press_force_within_5_percent_of_the_converged_force(device):
    """A 1 cm sphere pressed 3 mm into the block over 20 steps. Contact is nonlinear: with one
    Newton iteration the step misses the force almost entirely (measured 100 % low at 5k); the
    default's Newton test takes it to 0.03 % at 5k tets (docs/tradeoff.md), so 5 % (the
    target) fails only if Newton stopped early."""
    _, default, force = _default_and_reference("block", device)
    assert force["reference"] > 0.05  # [N] it does press
    assert abs(force["default"] - force["reference"]) <= 0.05 * force["reference"], force
    assert default.last_newton_iterations > 1


def test_cantilever_tip_within_2_percent_of_the_converged_tip(device):
    """The clamped beam sagging under gravity for 20 steps: the paper's cycle leaves its tip 89 %
    off at 5k (a bending mode its 3 sweeps barely reach); the default 0.5 % (docs/tradeoff.md)."""
    _, _, tip = _default_and_reference("cantilever", device)
    assert abs(tip["reference"]) > 1e-3  # [m]
    assert abs(tip["default"] - tip["reference"]) <= 0.02 * abs(tip["reference"]), tip


def test_palpation_wrench_follows_the_converged_solve(device):
    """The node's own step (`Simulation`, the device's 5 mm sphere with its contact ramp) pressing
    the block for 0.5 s at 50 Hz: every step's wrench within 5 % of the largest force of the
    converged run (Newton and MG-PCG to 1e-10). Newton to 1e-4 of the body's size stopped after
    one iteration here and was 40 % off (measured at 500 tets); the default's 1e-5 7e-6."""
    from gfem_app.bench import interactive

    runs = [interactive.run_scenario("palpate", 500, device, 0.02, 3, overrides, duration=0.5)
            for overrides in ({}, interactive.REFERENCE)]
    errors = interactive.force_errors(runs[0]["timeline"], runs[1]["timeline"])
    assert errors["reference_force_max_n"] > 0.05, errors  # [N] it presses
    assert errors["force_error_max"] <= 0.05, errors
