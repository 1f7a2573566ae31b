"""Backward Euler and static solves: assembly of eq. 3, patch tests, agreement between solvers."""

import numpy as np
import pytest
import warp as wp

from gfem_sim import build_model, Control, Material, SolverDirect, SolverError, SolverGalerkinMG, SolverPCG, State
from gfem_sim.linalg.linear_solvers import bsr_to_scipy
from gfem_sim.linalg.multigrid import MultigridOptions
import gfem_sim.mesh as mesh
from gfem_sim.solvers.implicit import SolverImplicit

MODELS = ["corotated", "stvk", "neohookean"]


def _small_model(device, material="neohookean", fixed_side=True, alpha=0.0, beta=0.0):
    m = mesh.box((0.1, 0.08, 0.06), (3, 2, 2))
    fixed = m.vertices[:, 0] < 1e-9 if fixed_side else np.zeros(m.node_count, bool)
    mat = Material(material, 5.0e4, 0.4, 1100.0, rayleigh_alpha=alpha, rayleigh_beta=beta)
    return build_model(m, mat, fixed, device=device)


@pytest.mark.parametrize("alpha,beta", [(0.0, 0.0), (2.0, 0.01)])
def test_first_newton_system_is_equation_3(device, alpha, beta):
    """A and b of the first Newton iteration, against M, f and K = df/dx by finite differences."""
    model = _small_model(device, alpha=alpha, beta=beta)
    n, dt = model.node_count, 0.02
    rng = np.random.default_rng(0)
    x_t = model.mesh.vertices + 0.004 * rng.standard_normal((n, 3))
    v_t = 0.2 * rng.standard_normal((n, 3))
    fixed = model.fixed_mask
    x_t[fixed] = model.mesh.vertices[fixed]
    v_t[fixed] = 0.0
    solver = SolverImplicit(model, SolverDirect(model).linear, newton_iterations=1, project_hessian=False)
    state, control = State(model, x_t, v_t), Control(model)
    captured = {}
    original = solver.linear.solve

    def spy(A, b, x):
        captured["A"], captured["b"] = bsr_to_scipy(A).toarray(), b.numpy().ravel().copy()
        original(A, b, x)

    solver.linear.solve = spy
    solver.step(state, State(model), control, dt)

    def f_int(x):
        positions = wp.array(x, dtype=wp.vec3d, device=device)
        solver.elastic_energy(positions)
        return solver.f_int.numpy().ravel().copy()

    h = 1e-7
    K = np.zeros((3 * n, 3 * n))
    for j in range(3 * n):
        xp, xm = x_t.copy().ravel(), x_t.copy().ravel()
        xp[j] += h
        xm[j] -= h
        K[:, j] = (f_int(xp.reshape(-1, 3)) - f_int(xm.reshape(-1, 3))) / (2 * h)
    M = np.repeat(model.mass_host, 3)
    g = np.tile(model.gravity, n)
    A_ref = np.diag((1 + dt * alpha) * M) + (dt * dt + dt * beta) * K
    b_ref = dt * (M * g - f_int(x_t)) - dt * alpha * M * v_t.ravel() - (dt * dt + dt * beta) * K @ v_t.ravel()
    # Dirichlet rows and columns: identity-like rows (own blocks only), zero right-hand side.
    d = np.repeat(fixed, 3)
    free = ~d
    scale = np.abs(A_ref).max()
    assert np.abs(captured["A"][np.ix_(free, free)] - A_ref[np.ix_(free, free)]).max() < 1e-6 * scale
    assert np.abs(captured["A"][np.ix_(free, d)]).max() == 0.0 and np.abs(captured["A"][np.ix_(d, free)]).max() == 0.0
    assert np.abs(captured["b"][free] - b_ref[free]).max() < 1e-6 * np.abs(b_ref).max()
    assert np.all(captured["b"][d] == 0.0)


def test_free_fall_is_exact(device):
    """No constraints, no deformation: one backward-Euler step gives v = v0 + g dt exactly."""
    model = _small_model(device, fixed_side=False)
    state, out = State(model), State(model)
    SolverDirect(model).step(state, out, Control(model), 0.01)
    assert np.allclose(out.velocities.numpy(), model.gravity * 0.01, atol=1e-12)
    assert np.allclose(out.positions.numpy(), model.mesh.vertices + model.gravity * 1e-4, atol=1e-14)


@pytest.mark.parametrize("material", MODELS)
def test_patch_test_reproduces_an_affine_field(device, material):
    """Boundary nodes placed by an affine map, no body force: the interior follows it exactly."""
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    boundary = np.zeros(m.node_count, bool)
    boundary[m.boundary_nodes] = True
    model = build_model(m, Material(material, 1.0e5, 0.3, 1000.0), boundary, gravity=(0.0, 0.0, 0.0), device=device)
    F = np.array([[1.05, 0.02, -0.01], [0.03, 0.97, 0.02], [0.00, -0.02, 1.02]])
    target = m.vertices @ F.T + np.array([0.01, -0.02, 0.005])
    start = m.vertices.copy()
    start[boundary] = target[boundary]  # interior starts at rest: the solver must find the field
    state = State(model, start)
    info = SolverDirect(model).solve_static(state, Control(model))
    assert info["converged"]
    assert np.abs(state.positions.numpy() - target).max() < 1e-10


def test_rigid_translation_is_preserved(device):
    """A body moving at constant velocity without gravity stays undeformed at that velocity."""
    model = _small_model(device, fixed_side=False)
    model.gravity[:] = 0.0
    v0 = np.array([0.3, -0.1, 0.2])
    state = State(model, velocities=np.tile(v0, (model.node_count, 1)))
    out = State(model)
    solver = SolverGalerkinMG(model, grid="4/all")
    for _ in range(5):
        solver.step(state, out, Control(model), 0.01)
        state, out = out, state
    assert np.allclose(state.velocities.numpy(), v0, atol=1e-12)
    assert np.allclose(state.positions.numpy(), model.mesh.vertices + 0.05 * v0, atol=1e-12)


def test_multigrid_cycles_match_the_direct_step(device):
    """With enough cycles and Newton iterations, the multigrid step is the converged step."""
    m = mesh.sphere(0.1, 8)
    model = build_model(m, Material("neohookean", 2.0e4, 0.45, 1000.0), m.vertices[:, 2] > 0.08, device=device)
    options = MultigridOptions(smoother="gauss_seidel", pre_sweeps=1, post_sweeps=1, coarse_solver="cholesky", cycles=80)
    mg = SolverGalerkinMG(model, grid="20/all", options=options, newton_iterations=6)
    ref = SolverDirect(model)
    s0 = State(model)
    a, b, control = State(model), State(model), Control(model)
    for k in range(3):
        mg.step(s0, a, control, 0.02)
        ref.step(s0, b, control, 0.02)
        d_ref = b.positions.numpy() - s0.positions.numpy()
        err = np.linalg.norm(a.positions.numpy() - b.positions.numpy()) / np.linalg.norm(d_ref)
        assert err < 1e-6, f"step {k}: {err:.2e}"
        s0.assign(b)


def test_pcg_to_tolerance_matches_direct(device):
    model = _small_model(device)
    s0, a, b, control = State(model), State(model), State(model), Control(model)
    SolverPCG(model, iterations=2000, tol=1e-12, newton_iterations=8).step(s0, a, control, 0.01)
    SolverDirect(model).step(s0, b, control, 0.01)
    d = b.positions.numpy() - s0.positions.numpy()
    assert np.linalg.norm(a.positions.numpy() - b.positions.numpy()) < 1e-7 * np.linalg.norm(d)


def test_imposed_velocity_moves_the_fixed_nodes(device):
    model = _small_model(device)
    control = Control(model)
    control.set_fixed_velocity([0.0, 0.0, 0.1])
    s0, s1 = State(model), State(model)
    SolverDirect(model).step(s0, s1, control, 0.01)
    moved = s1.positions.numpy()[model.fixed_mask] - model.mesh.vertices[model.fixed_mask]
    assert np.allclose(moved, [0.0, 0.0, 0.001], atol=1e-15)


def test_bad_solver_settings_are_refused(device):
    model = _small_model(device)
    with pytest.raises(SolverError, match="newton_iterations"):
        SolverGalerkinMG(model, grid="4/all", newton_iterations=0)
    with pytest.raises(SolverError, match="dt"):
        SolverGalerkinMG(model, grid="4/all").step(State(model), State(model), Control(model), 0.0)
    with pytest.raises(SolverError, match="grid"):
        SolverGalerkinMG(model, grid="500/all")


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device; CI has none (run on the H100 with the GPU job)")
def test_cuda_graph_step_matches_cpu():
    """The captured CUDA-graph step computes what the CPU step computes (float64, so only the
    order of atomic additions differs)."""
    m = mesh.sphere(0.1, 10)
    fixed = m.vertices[:, 2] > 0.08
    results = {}
    for dev in ("cpu", "cuda:0"):
        model = build_model(m, Material("neohookean", 2.0e4, 0.45, 1000.0), fixed, device=dev)
        solver = SolverGalerkinMG(model, grid="30/all")
        a, b, control = State(model), State(model), Control(model)
        for _ in range(10):
            solver.step(a, b, control, 0.01)
            a, b = b, a
        results[dev] = a.positions.numpy() - m.vertices
        if dev != "cpu":
            assert solver.use_graph and len(solver.graphs) == 2
    diff = np.abs(results["cpu"] - results["cuda:0"]).max() / np.abs(results["cpu"]).max()
    assert diff < 1e-9


def test_sliding_constraints_give_uniaxial_stress(device):
    """Symmetry planes held in their normal component only and the top pressed 5 % down: the
    corotated body is in exact uniaxial stress, so its sides bulge by nu * 5 % (Poisson), with
    lam_lateral = 1 - nu (lam_z - 1) for this energy at any strain."""
    m = mesh.box((0.1, 0.1, 0.1), (4, 4, 4))
    X = m.vertices
    held = np.zeros((m.node_count, 3), bool)
    held[X[:, 0] < 1e-9, 0] = True
    held[X[:, 1] < 1e-9, 1] = True
    held[X[:, 2] < 1e-9, 2] = True
    top = X[:, 2] > 0.1 - 1e-9
    held[top, 2] = True
    nu = 0.3
    model = build_model(m, Material("corotated", 1.0e5, nu, 1000.0), held, gravity=(0.0, 0.0, 0.0), device=device)
    start = X.copy()
    start[top, 2] = 0.095
    state = State(model, start)
    assert SolverDirect(model).solve_static(state, Control(model))["converged"]
    lateral = 1.0 - nu * (0.95 - 1.0)
    expected = X * np.array([lateral, lateral, 0.95])
    assert np.abs(state.positions.numpy() - expected).max() < 1e-10
