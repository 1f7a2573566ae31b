"""`solver: auto` (gfem_sim/auto.py): the cheapest measured model that meets a scene's target."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gfem_app.bench import tradeoff as bt
import gfem_sim
from gfem_sim.auto import _scenario, choose
from gfem_sim.embedding import embedding
from gfem_sim.errors import SceneError
from gfem_sim.scene.scene import load_scene
from gfem_sim.scene.solver_options import solver_from_config

STEPS = 6


@pytest.fixture(scope="module")
def device():
    return gfem_sim.init("cpu")


def _error_and_time(scene, cfg, reference, rest, device, embed=None):
    """(trajectory error on the full mesh, median ms/step) of `cfg` on `scene`, run afresh."""
    scenario = _scenario(scene, device, STEPS)
    run = bt.run_trajectory(scenario, solver_from_config(dict(cfg), scenario.model))
    assert run["failure"] is None and len(run["positions"]) == STEPS
    positions = run["positions"] if embed is None else [embed @ x for x in run["positions"]]
    return float(bt.trajectory_errors(positions, reference, rest, scale="run").max()), float(np.median(run["times_ms"]))


@pytest.mark.parametrize("name, accuracy", [("cantilever", 0.1), ("hanging_sphere", 0.03)])
def test_auto_meets_its_target_and_is_not_slower_than_a_fixed_preset_that_does(name, accuracy, device):
    scene = load_scene(name, resolution=2000)
    scene.solver = {"name": "auto", "accuracy": accuracy, "calibration_steps": STEPS}
    choice = choose(scene, device)
    assert choice.met, choice.reason
    # Checked afresh, not from the calibration's own numbers: the chosen model's trajectory against
    # the converged reference on the scene's mesh, measured at the scene's nodes.
    full = _scenario(scene, device, STEPS)
    reference = bt.run_trajectory(full, bt.make_stepper(bt.CONFIGS["direct"], full))["positions"]
    rest = scene.mesh.vertices
    error, chosen_ms = _error_and_time(choice.scene, choice.solver, reference, rest, device, choice.embedding)
    assert error <= accuracy, (error, choice.reason)
    # The fixed presets on the scene's own mesh: the paper's cycle, the V-cycle, the converged solve.
    presets = {"paper": {"name": "multigrid", "preset": "paper"}, "vcycle": {"name": "multigrid", "preset": "vcycle"},
               "direct": {"name": "direct"}}
    meeting = {}
    for label, cfg in presets.items():
        e, ms = _error_and_time(scene, cfg, reference, rest, device)
        if e <= accuracy:
            meeting[label] = ms
    assert meeting, "the converged solve meets any target on its own mesh"
    # Times from the same process, one after the other; 25 % for timing noise on a shared machine
    # (measured at 5k: auto 3x faster than the fastest such preset on the cantilever, 22x on the sphere).
    assert chosen_ms <= 1.25 * min(meeting.values()), (chosen_ms, meeting, choice.reason)
    assert choice.report()["chosen"]["error"] <= accuracy


def test_tighter_targets_cost_more(device):
    scene = load_scene("hanging_sphere", resolution=2000)
    picks = {}
    for accuracy in (0.5, 0.03):
        scene.solver = {"name": "auto", "accuracy": accuracy, "calibration_steps": STEPS}
        picks[accuracy] = choose(scene, device).report()["chosen"]
    assert picks[0.5]["error"] <= 0.5 and picks[0.03]["error"] <= 0.03
    assert picks[0.5]["step_ms"] < picks[0.03]["step_ms"], picks  # a loose target buys a cheaper model


def test_embedding_moves_fine_points_exactly_with_affine_motion():
    fine, coarse = load_scene("cantilever", resolution=3000), load_scene("cantilever", resolution=400)
    W = embedding(coarse.mesh, fine.mesh.vertices)
    A, b = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.2]]), np.array([0.1, -0.2, 0.3])
    moved = W @ (coarse.mesh.vertices @ A.T + b)
    assert np.abs(moved - (fine.mesh.vertices @ A.T + b)).max() < 1e-12  # barycentric weights sum to 1
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0)


def test_gfem_run_with_an_auto_scene_reports_its_choice(tmp_path):
    (tmp_path / "auto_cantilever.yaml").write_text(
        "name: auto_cantilever\nmesh: {type: beam, length: 1.0, width: 0.1, height: 0.1}\n"
        "material: {model: corotated, youngs_modulus: 1.0e8, poisson_ratio: 0.3, density: 1000.0}\n"
        "fixed:\n  - slab: {axis: x, end: min, thickness: 1.0e-6}\n"
        "dt: 0.005\nsteps: 4\nresolution: 1500\nmetrics: [tip_deflection]\n"
        "solver: {name: auto, accuracy: 0.2, calibration_steps: 4}\n")
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", "run", str(tmp_path / "auto_cantilever.yaml"), "--device", "cpu",
                          "--json"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    auto = result["auto"]
    assert auto["met"] and auto["chosen"]["error"] <= 0.2 and "fastest" in auto["reason"]
    assert result["sim_tet_count"] == auto["chosen"]["tets"]
    assert result["tet_count"] >= result["sim_tet_count"]  # reported on the full mesh, embedded
    assert np.isfinite(result["tip_deflection_m"])


def test_bad_auto_options_are_refused(tmp_path):
    for bad, field in (("accuracy: -1", "solver.accuracy"), ("coarsen: 3", "solver.coarsen"), ("sweeps: 3", "sweeps")):
        (tmp_path / "s.yaml").write_text(
            "name: s\nmesh: {type: beam, length: 1.0, width: 0.1, height: 0.1}\n"
            "material: {model: corotated, youngs_modulus: 1.0e8, poisson_ratio: 0.3, density: 1000.0}\n"
            f"fixed:\n  - slab: {{axis: x, end: min, thickness: 1.0e-6}}\nsolver: {{name: auto, {bad}}}\n")
        with pytest.raises(SceneError, match=field):
            load_scene(tmp_path / "s.yaml")
