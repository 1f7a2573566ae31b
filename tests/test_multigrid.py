"""Galerkin multigrid: the coarse operators are U^T A U, and iterated cycles solve A x = b."""

import numpy as np
import pytest
import scipy.sparse.linalg as spsl
import warp as wp

from gfem_sim import build_model, Control, Material, SolverError, State
from gfem_sim.fem import assembly
from gfem_sim.linalg.hierarchy import build_hierarchy, parse_grid
from gfem_sim.linalg.linear_solvers import bsr_to_scipy
from gfem_sim.linalg.multigrid import _bsr_to_dense, GalerkinMultigrid, MultigridOptions
import gfem_sim.mesh as mesh
from gfem_sim.solvers.multigrid import SolverGalerkinMG


def _system(model, dt=0.01, seed=0):
    """The first Newton system of a backward-Euler step from a random velocity field."""
    solver = SolverGalerkinMG(model, grid="4/all")  # only its assembly buffers are used here
    state, control = State(model), Control(model)
    rng = np.random.default_rng(seed)
    state.velocities.assign(0.1 * rng.standard_normal((model.node_count, 3)))
    n = model.node_count
    wp.launch(assembly.begin_step, dim=n, inputs=[state.velocities, model.fixed, control.fixed_velocity], outputs=[solver.v_k], device=model.device)
    wp.launch(assembly.linearization_point, dim=n, inputs=[state.positions, solver.v_k, dt, 0.0, 1], outputs=[solver.x_lin, solver.w, solver.x_end], device=model.device)
    solver._assemble(solver.x_lin, solver.w, dt * dt, 1.0, control, state.velocities, dt, 1.0)
    return solver.A, solver.b


@pytest.fixture(scope="module")
def sphere_model(device):
    m = mesh.sphere(0.1, 10)
    fixed = m.vertices[:, 2] > 0.08
    return build_model(m, Material("neohookean", 1.0e5, 0.45, 1000.0), fixed, device=device)


def _prolongation(hierarchy, node_count):
    """U_1 (3n x 12k) and the deeper I12 blocks, built densely from their definition (eq. 17-18)."""
    levels = hierarchy.levels
    Y = hierarchy.homogeneous
    U = np.zeros((3 * node_count, 12 * levels[0].count))
    for i, h in enumerate(levels[0].handle_of):
        if h >= 0:
            U[3 * i : 3 * i + 3, 12 * h : 12 * h + 12] = np.kron(Y[i][None, :], np.eye(3))
    deeper = []
    for finer, coarse in zip(levels[:-1], levels[1:]):
        P = np.zeros((12 * finer.count, 12 * coarse.count))
        for i, h in enumerate(coarse.handle_of):
            if h >= 0:
                P[12 * i : 12 * i + 12, 12 * h : 12 * h + 12] = np.eye(12)
        deeper.append(P)
    return U, deeper


@pytest.mark.parametrize("grid", ["6/all", "3/12/all", "2/5/15/all"])
def test_galerkin_operators_equal_dense_triple_products(device, grid):
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    model = build_model(m, Material("corotated", 1.0e5, 0.3, 1000.0), m.vertices[:, 2] < 1e-9, device=device)
    A, _ = _system(model)
    mg = GalerkinMultigrid(model, build_hierarchy(m, model.fixed_mask, model.pattern, grid), MultigridOptions(coarse_solver="cholesky"))
    mg.prepare(A)
    U, deeper = _prolongation(mg.hierarchy, model.node_count)
    dense = U.T @ bsr_to_scipy(A).toarray() @ U
    for k, level in enumerate(mg.levels):
        if k > 0:
            dense = deeper[k - 1].T @ dense @ deeper[k - 1]
        ours = _bsr_to_dense(level.A)
        scale = np.abs(dense).max()
        assert np.abs(ours - dense).max() <= 1e-12 * scale, f"level {k + 2}"
        assert np.abs(ours - ours.T).max() <= 1e-12 * scale, f"level {k + 2} not symmetric"
        assert np.linalg.eigvalsh(ours).min() >= -1e-10 * scale, f"level {k + 2} not PSD"


# Measured factors: l1-Jacobi 0.92, damped Jacobi 0.81, Gauss-Seidel 0.80, Chebyshev 0.70,
# the paper's cycle (l1-Jacobi, no post-smoothing) 0.94. l1-Jacobi smooths less than damped
# Jacobi but never overshoots, which keeps one-cycle time steps stable (smoothers.py).
CASES = [
    ("20/all", MultigridOptions(smoother="jacobi", pre_sweeps=3, post_sweeps=3, coarse_solver="cholesky"), 0.95),
    ("20/all", MultigridOptions(smoother="damped_jacobi", pre_sweeps=3, post_sweeps=3, coarse_solver="cholesky"), 0.85),
    ("20/all", MultigridOptions(smoother="gauss_seidel", pre_sweeps=1, post_sweeps=1, coarse_solver="cholesky"), 0.85),
    ("20/all", MultigridOptions(smoother="chebyshev", pre_sweeps=3, post_sweeps=3, coarse_solver="cholesky"), 0.8),
    ("20/100/all", MultigridOptions(smoother="gauss_seidel", pre_sweeps=1, post_sweeps=1, coarse_solver="cg", coarse_iterations=60), 0.85),
    # The paper's cycle: 3 Jacobi sweeps, no post-smoothing, 20 CG iterations on 50 handles.
    ("50/all", MultigridOptions(smoother="jacobi", pre_sweeps=3, post_sweeps=0, coarse_solver="cg", coarse_iterations=20), 0.96),
]


@pytest.mark.parametrize("grid,options,bound", CASES, ids=[f"{g}-{o.smoother}-{o.coarse_solver}" for g, o, _ in CASES])
def test_iterated_cycles_converge_to_the_direct_solution(sphere_model, grid, options, bound):
    A, b = _system(sphere_model)
    x_ref = spsl.spsolve(bsr_to_scipy(A).tocsc(), b.numpy().ravel())
    mg = GalerkinMultigrid(sphere_model, build_hierarchy(sphere_model.mesh, sphere_model.fixed_mask, sphere_model.pattern, grid), options)
    mg.prepare(A)
    x = wp.zeros(sphere_model.node_count, dtype=wp.vec3d, device=sphere_model.device)
    errors = []
    for _ in range(400):
        mg.solve(A, b, x)
        errors.append(np.linalg.norm(x.numpy().ravel() - x_ref) / np.linalg.norm(x_ref))
        if errors[-1] < 1e-7:
            break
    errors = np.array(errors)
    assert errors[-1] < 1e-6, f"did not reach 1e-6 in {errors.shape[0]} cycles: {errors[-1]:.2e}"
    # Asymptotic convergence factor per cycle, fitted over the second half of the iterations.
    half = errors[errors.shape[0] // 2 :]
    factor = np.exp(np.polyfit(np.arange(half.shape[0]), np.log(half), 1)[0])
    assert factor < bound, f"convergence factor {factor:.3f} per cycle exceeds {bound}"


def test_hierarchy_samples_and_geodesic_assignment(sphere_model):
    h = build_hierarchy(sphere_model.mesh, sphere_model.fixed_mask, sphere_model.pattern, "8/40/all")
    first, second = h.levels
    assert first.count == 40 and second.count == 8
    assert np.unique(first.sample_nodes).shape[0] == 40
    assert set(second.sample_nodes) <= set(first.sample_nodes)  # Omega_3 within Omega_2 (eq. 15)
    free = ~sphere_model.fixed_mask
    assert np.all(first.handle_of[free] >= 0) and np.all(first.handle_of[~free] == -1)
    # Each free node belongs to a geodesically nearest sample: exactly, in the whole length units
    # the hierarchy measures in (ties are exact there, and any of the tied samples will do), and
    # to rounding of those units in plain rest lengths.
    from scipy.sparse.csgraph import dijkstra

    from gfem_sim.linalg.hierarchy import length_graph

    nodes = np.flatnonzero(free)
    d = dijkstra(length_graph(sphere_model.mesh), directed=False, indices=first.sample_nodes)
    assert np.array_equal(d[first.handle_of[free], nodes], d.min(axis=0)[free])
    d = dijkstra(sphere_model.mesh.node_adjacency, directed=False, indices=first.sample_nodes)
    assert np.all(np.isclose(d[first.handle_of[free], nodes], d.min(axis=0)[free]))


@pytest.mark.parametrize("clustering", ["geodesic", "euclidean"])
def test_the_handles_do_not_depend_on_rounding(device, clustering):
    """The block scene's graded lattice has many equal distances between nodes; with float
    lengths, the last bits (which differ between CPUs) chose among the tied samples: moving the
    rest positions by 1e-16 of the body's size changed 4 to 12 of the 50 samples (measured).
    With lengths in whole DISTANCE_UNITs the ties are exact and go to the lowest index, so the
    hierarchy built from rest positions rounded otherwise (conftest.perturbed, 1e-16 and 1e-12)
    is the same. (Euclidean clustering: its samples; nodes join the nearest by a k-d tree.)"""
    from conftest import perturbed
    from gfem_sim.mesh import TetMesh
    from gfem_sim.scene import load_scene

    scene = load_scene("block")
    m = scene.mesh
    reference = build_hierarchy(m, scene.fixed_mask, scene.build_model(device).pattern, "50/all", clustering).levels[0]
    for scale, seed in ((1e-16, 1), (1e-16, 2), (1e-12, 3)):
        moved = TetMesh(perturbed(m.vertices, scale, seed), m.tets)
        level = build_hierarchy(moved, scene.fixed_mask, scene.build_model(device).pattern, "50/all", clustering).levels[0]
        assert np.array_equal(level.sample_nodes, reference.sample_nodes), (scale, seed)
        if clustering == "geodesic":
            assert np.array_equal(level.handle_of, reference.handle_of), (scale, seed)


@pytest.mark.parametrize("grid,message", [
    ("50", "end in '/all'"), ("all", "end in '/all'"), ("x/all", "integers"),
    ("1000/50/all", "coarser"), ("0/all", ">= 1"), ("5000/all", "coarser"),
])
def test_bad_grid_names_the_problem(grid, message):
    with pytest.raises(SolverError, match=message):
        parse_grid(grid, node_count=1000)


def test_coarse_matrices_are_ready_for_a_cuda_graph_capture(sphere_model):
    """Every coarse operator's row tasks exist once the solver is built: a CUDA graph capture of
    the step cannot read a matrix pattern back to the host (on cuda, the first captured step
    failed with CUDA error 906 while these were computed lazily)."""
    from gfem_sim.linalg import sparse as linalg

    solver = SolverGalerkinMG(sphere_model, grid="3/12/all")
    assert len(solver.linear.levels) == 2  # a handle rebuild builds a new GalerkinMultigrid the same way
    for lvl in solver.linear.levels:
        assert lvl.A in linalg._ROW_TASKS


def test_coarsening_caps_the_coarsest_level_only():
    """`coarsening` c: the coarsest level keeps at most 1/c of the unknowns below it (3 per free
    node, 12 per handle), at least one handle; the other levels and an uncapped grid stay."""
    from gfem_sim.linalg.hierarchy import coarsest_count

    assert coarsest_count([50], 150, 0.0) == [50]  # off
    assert coarsest_count([50], 150, 4.0) == [9]  # 450 unknowns / 4 = 112 -> 9 handles (108)
    assert coarsest_count([50], 2000, 4.0) == [50]  # 6000 / 4 = 1500 >= 600: as given
    assert coarsest_count([1000, 50], 8000, 4.0) == [1000, 50]  # 12000 / 4 = 3000 >= 600
    assert coarsest_count([1000, 400], 8000, 4.0) == [1000, 250]
    assert coarsest_count([50], 3, 4.0) == [1]


def test_the_accurate_presets_capped_coarse_level_gives_the_same_step(device):
    """The accurate preset caps the block's 50 handles at 500 tets (150 free nodes: 9 handles).
    Newton's test, not the coarse space, sets its accuracy: a pressing step agrees with the
    uncapped one to well within that test (measured 2e-5 of the force on the node's palpation)."""
    from gfem_sim.scene import load_scene
    from gfem_sim.simulation import device_tool, Simulation

    scene = load_scene("block", resolution=500)
    forces, handles = [], []
    for overrides in ({}, {"coarsening": 0.0}):
        sim = Simulation(scene, device, device_tool(scene), solver_overrides=overrides)
        handles.append(sim.solver.hierarchy.handle_counts)
        top = scene.mesh.vertices[:, 2].max()
        for k in range(6):
            sim.set_tool_pose([0.0, 0.0, top + sim.tool.radius - 0.0005 * (k + 1)], [0.0, 0.0, 0.0, 1.0])
            report = sim.step()
        forces.append(report.force)
    assert handles == [[9], [50]]
    assert forces[1][2] > 0.05  # [N] it presses
    assert np.abs(forces[0] - forces[1]).max() <= 1e-3 * np.linalg.norm(forces[1]), forces
