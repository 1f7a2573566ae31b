"""Multigrid-preconditioned CG (preset "pcg"): converged linear solves, free motion kept, one-step
accuracy against the converged backward-Euler step, and the scene options that control it."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse.linalg as spsl
import warp as wp

from gfem_sim import build_model, Control, Material, SceneError, State
from gfem_sim.fem import assembly
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.linalg.hierarchy import build_hierarchy
from gfem_sim.linalg.linear_solvers import bsr_to_scipy
from gfem_sim.linalg.mg_pcg import MultigridPCG
from gfem_sim.linalg.multigrid import PRESETS, GalerkinMultigrid
import gfem_sim.mesh as mesh
from gfem_sim.scene import load_scene
from gfem_sim.scene.solver_options import solver_from_config, solver_spec
from gfem_sim.solvers.implicit import SolverDirect
from gfem_sim.solvers.multigrid import SolverGalerkinMG

PCG = {"name": "multigrid", "grid": "50/all", "preset": "pcg"}
DEFAULT = {"name": "multigrid", "grid": "50/all"}
"""The scenes' default: preset accurate (CG to 1e-2, Newton to 1e-5 of the body's size)."""


def _first_newton_system(model, dt=0.01, seed=0):
    """A and b of the first Newton iteration of a step from a random velocity field."""
    solver = SolverGalerkinMG(model, grid="4/all")  # only its assembly buffers are used here
    state, control = State(model), Control(model)
    state.velocities.assign(0.1 * np.random.default_rng(seed).standard_normal((model.node_count, 3)))
    n, dev = model.node_count, model.device
    wp.launch(assembly.begin_step, dim=n, inputs=[state.velocities, model.fixed, control.fixed_velocity], outputs=[solver.v_k], device=dev)
    wp.launch(assembly.linearization_point, dim=n, inputs=[state.positions, solver.v_k, dt, 0.0, 1],
              outputs=[solver.x_lin, solver.w, solver.x_end], device=dev)
    solver._assemble(solver.x_lin, solver.w, dt * dt, 1.0, control, state.velocities, dt, 1.0)
    return solver.A, solver.b


def test_pcg_converges_to_the_direct_solution_in_iterations_independent_of_the_mesh(device):
    # A residual of 1e-10 bounds the relative error by cond(A) 1e-10; this system's measured
    # error/residual ratio is below 20, so 1e-8 holds with margin. The coarse grid keeps a fixed
    # ratio (a handle per 8 nodes, factored exactly): the two-grid setting whose iteration count
    # must not grow with the mesh (a fixed 50 handles does grow: docs/tradeoff.md).
    iterations = {}
    for tets in (2000, 20000):
        model = load_scene("hanging_sphere", resolution=tets).build_model(device=device)
        A, b = _first_newton_system(model)
        hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, f"{model.node_count // 8}/all")
        options = replace(PRESETS["pcg"], pre_sweeps=4, post_sweeps=4, tolerance=1e-10, max_iterations=100)
        solver = MultigridPCG(model, GalerkinMultigrid(model, hierarchy, options))
        x = wp.zeros_like(b)
        solver.prepare(A)
        solver.reset_counts()
        solver.solve(A, b, x)
        count, converged = solver.counts()
        reference = spsl.spsolve(bsr_to_scipy(A).tocsc(), b.numpy().ravel())
        error = np.linalg.norm(x.numpy().ravel() - reference) / np.linalg.norm(reference)
        iterations[model.tet_count] = count
        print(f"{model.tet_count} tets: {count} iterations, relative error {error:.1e}")
        assert converged
        assert error <= 1e-8
    few, many = (iterations[k] for k in sorted(iterations))
    assert many <= 1.5 * few, iterations


STIFF = Material("neohookean", 1.0e8, 0.49, 1000.0)


def _fall(model, cfg, steps=10, dt=1.0 / 30.0):
    solver = solver_from_config(cfg, model)
    a, b, control = State(model), State(model), Control(model)
    for _ in range(steps):
        solver.step(a, b, control, dt)
        a, b = b, a
    return a.positions.numpy() - model.mesh.vertices, solver


@pytest.mark.parametrize("cfg", [PCG, DEFAULT], ids=["pcg", "default"])
def test_a_stiff_unclamped_block_falls_as_the_converged_solve(device, cfg):
    # 10 steps of 1/30 s: backward Euler's fall is 0.6 m; the paper's cycle moves it 0.1 mm
    # (a rigid translation is a smooth mode its 3 sweeps and 20 coarse iterations barely reach).
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    model = build_model(m, STIFF, np.zeros(m.node_count, bool), device=device)
    reference, _ = _fall(model, {"name": "direct"})
    moved, solver = _fall(model, cfg)
    fall = -reference[:, 2].mean()
    assert fall > 0.5
    assert np.linalg.norm(moved - reference, axis=1).max() <= 1e-2 * fall
    assert solver.last_linear_converged and solver.last_linear_iterations > 0


@pytest.mark.parametrize("cfg", [{**PCG, "newton_iterations": 10, "newton_tol": 1e-6}, DEFAULT], ids=["pcg", "default"])
def test_a_piece_free_of_a_clamped_box_falls_as_the_converged_solve(device, cfg):
    # Two boxes, one clamped at its base, one 5 cm beside it touching nothing (a piece cut free):
    # the geodesic handles never span both, and the free one must fall as the reference does.
    a = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    b = mesh.box((0.1, 0.1, 0.1), (4, 4, 4), origin=(0.15, 0.0, 0.0))
    m = mesh.validate(np.vstack([a.vertices, b.vertices]), np.vstack([a.tets, b.tets + a.node_count]))
    model = build_model(m, STIFF, (m.vertices[:, 2] < 1e-9) & (m.vertices[:, 0] < 0.11), device=device)
    piece = np.arange(a.node_count, m.node_count)
    reference, _ = _fall(model, {"name": "direct"})
    moved, solver = _fall(model, cfg)
    fall = -reference[piece, 2].mean()
    assert fall > 0.5
    assert np.linalg.norm(moved - reference, axis=1).max() <= 1e-2 * fall
    assert solver.last_newton_iterations < 10  # Newton's own test stopped it


def test_one_step_error_against_the_converged_step_on_the_hanging_sphere(device):
    scene = load_scene("hanging_sphere", resolution="5k")
    model = scene.build_model(device=device)
    reference = SolverDirect(model)
    state, scratch, control = State(model), State(model), Control(model)
    for _ in range(5):  # a moving, deformed start
        reference.step(state, scratch, control, 0.01)
        state, scratch = scratch, state
    x0 = state.positions.numpy().copy()
    reference.step(state, scratch, control, 0.01)
    d_ref = scratch.positions.numpy() - x0
    solver = solver_from_config(PCG, model)
    solver.step(state, scratch, control, 0.01)
    d = scratch.positions.numpy() - x0
    error = np.linalg.norm(d - d_ref) / np.linalg.norm(d_ref)
    print(f"one-step error {error:.1e}, {solver.last_linear_iterations} CG iterations")
    assert error <= 1e-2


def test_scene_options_tolerance_and_caps(device):
    assert solver_spec({**PCG, "tolerance": 1e-4, "max_iterations": 30, "newton_tol": 1e-6})
    for bad in ({"tolerance": 0.0}, {"tolerance": 2.0}, {"max_iterations": 0}, {"newton_tol": -1.0}):
        with pytest.raises(SceneError, match=next(iter(bad))):
            solver_spec({**PCG, **bad})
    with pytest.raises(SceneError, match="tolerance"):
        solver_spec({"name": "pcg", "tolerance": 1e-4})  # block-Jacobi PCG's own is `tol`
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    model = build_model(m, Material("neohookean", 1.0e5, 0.45, 1000.0), m.vertices[:, 2] < 1e-9, device=device)
    # 4 handles (50 would span this small box's 375 unknowns: exact in two iterations).
    capped = solver_from_config({**PCG, "grid": "4/all", "tolerance": 1e-12, "max_iterations": 2, "newton_iterations": 3}, model)
    assert isinstance(capped.linear, MultigridPCG) and capped.linear.capturable  # device Cholesky, device stop test
    a, b = State(model), State(model)
    capped.step(a, b, Control(model), 0.01)
    assert capped.last_newton_iterations == 3
    assert capped.last_linear_iterations == 3 * 2  # the cap per solve, three Newton solves
    assert not capped.last_linear_converged
    paper = solver_from_config({"name": "multigrid", "grid": "50/all", "preset": "paper"}, model)
    assert isinstance(paper.linear, GalerkinMultigrid) and paper.last_linear_iterations is None


def test_the_haptic_local_model_preconditions_with_the_solvers_own_cycle(device):
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    model = build_model(m, Material("neohookean", 1.0e5, 0.45, 1000.0), m.vertices[:, 2] < 1e-9, device=device)
    solver = solver_from_config({**PCG, "grid": "4/all"}, model)
    assert LocalContactSolver(solver)._preconditioner() is solver.linear.multigrid
