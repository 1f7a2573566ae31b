"""The accurate solve without host round trips: the device Cholesky of the coarsest level, and CG
whose stop test runs on the device (`wp.capture_while`), captured in a graph and replayed.

Warp 1.19 captures graphs on the CPU too (APIC), so the captured loop is tested here on `cpu`
with the same code the CUDA graph runs; tests/test_solver.py compares the captured step on
`cuda` against the CPU."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse.linalg as spsl
import warp as wp
import warp.sparse as wps

from gfem_sim import Control, State
from gfem_sim.fem.contact import Tool
from gfem_sim.linalg.dense_cholesky import DeviceCholesky
from gfem_sim.linalg.device_cg import DeviceCG
from gfem_sim.linalg.hierarchy import build_hierarchy
from gfem_sim.linalg.linear_solvers import FlexibleCG, bsr_to_scipy
from gfem_sim.linalg.mg_pcg import MultigridPCG
from gfem_sim.linalg.multigrid import PRESETS, GalerkinMultigrid, _bsr_to_dense
from gfem_sim.linalg.sparse import mat12d, vec12d
from gfem_sim.scene import load_scene
from gfem_sim.solvers.multigrid import SolverGalerkinMG
from test_mg_pcg import _first_newton_system

# Round-off of a Cholesky factor: |L - L_numpy| <= c n eps |A| / |L| (Higham, Thm 10.3, with the
# factor's growth bounded for SPD matrices); n = 600 at most here, so 1e-12 relative is ~7 eps n.
ROUND_OFF = 1e-12


def _random_spd_bsr(count, seed, device):
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((12 * count, 12 * count))
    dense = m @ m.T + 12 * count * np.eye(12 * count)
    rows, cols = np.divmod(np.arange(count * count), count)
    blocks = np.stack([dense[12 * r:12 * r + 12, 12 * c:12 * c + 12] for r, c in zip(rows, cols)])
    A = wps.bsr_from_triplets(count, count, wp.array(rows, dtype=wp.int32, device=device),
                              wp.array(cols, dtype=wp.int32, device=device), wp.array(blocks, dtype=mat12d, device=device))
    return A, dense, rows, cols


@pytest.mark.parametrize("solve", ["substitution", "inverse"])
@pytest.mark.parametrize("method", ["single_block", "right_looking"])
@pytest.mark.parametrize("count", [1, 7, 50])  # 12 rows (one padded tile), 84 (three tiles), 600 (the default coarse grid)
def test_device_cholesky_equals_numpy(device, count, method, solve):
    A, dense, rows, cols = _random_spd_bsr(count, count, device)
    chol = DeviceCholesky(rows, cols, count, device, relative_shift=0.0, method=method, solve=solve)
    chol.factor(A)
    L = chol.L.numpy()
    expected = np.linalg.cholesky(dense)
    assert np.abs(L[:12 * count, :12 * count] - expected).max() <= ROUND_OFF * np.abs(expected).max()
    assert np.array_equal(L[12 * count:, 12 * count:], np.eye(chol.padded - 12 * count))  # the padding is an identity
    b = np.random.default_rng(1).standard_normal((count, 12))
    x = wp.zeros(count, dtype=vec12d, device=device)
    chol.solve(wp.array(b, dtype=vec12d, device=device), x)
    reference = np.linalg.solve(dense, b.ravel())
    assert np.abs(x.numpy().ravel() - reference).max() <= ROUND_OFF * np.abs(reference).max() * np.linalg.cond(dense)
    if solve == "inverse":  # formed as L^-T L^-1: the inverse and symmetric, to round-off
        inverse = chol.inverse.numpy()[:12 * count, :12 * count]
        expected_inverse = np.linalg.inv(dense)
        assert np.abs(inverse - expected_inverse).max() <= ROUND_OFF * np.abs(expected_inverse).max() * np.linalg.cond(dense)
        assert np.abs(inverse - inverse.T).max() <= ROUND_OFF * np.abs(inverse).max()


def test_device_cholesky_of_a_galerkin_operator_equals_lapack(device):
    """The real coarsest operator of a hanging sphere's Newton matrix, shifted as the host path shifts it."""
    model = load_scene("hanging_sphere", resolution=2000).build_model(device=device)
    A, _ = _first_newton_system(model)
    hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, "50/all")
    multigrid = GalerkinMultigrid(model, hierarchy, PRESETS["pcg"])
    multigrid.prepare(A)
    coarse = multigrid.levels[-1]
    dense = _bsr_to_dense(coarse.A)
    dense[np.diag_indices_from(dense)] += 1e-12 * np.abs(np.diag(dense)).max()
    expected = np.linalg.cholesky(dense)
    n = dense.shape[0]
    assert n == 600
    L = multigrid._dense.L.numpy()[:n, :n]
    assert np.abs(L - expected).max() <= ROUND_OFF * np.abs(expected).max()


@pytest.fixture(scope="module")
def newton_system(device):
    model = load_scene("hanging_sphere", resolution=2000).build_model(device=device)
    A, b = _first_newton_system(model)
    hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, "50/all")
    options = replace(PRESETS["pcg"], tolerance=1e-8)
    return model, A, b, GalerkinMultigrid(model, hierarchy, options)


def test_device_loop_gives_the_host_loops_iterates(newton_system):
    """DeviceCG (stop test on the device) and FlexibleCG (stop test on the host) run the same
    arithmetic: same iteration count, same solution to round-off, at each cap."""
    model, A, b, multigrid = newton_system
    multigrid.prepare(A)
    precondition = lambda r, z: multigrid.precondition(A, r, z, 4)  # noqa: E731
    for maxiter in (3, 200):
        host, on_device = wp.zeros_like(b), wp.zeros_like(b)
        info = FlexibleCG(model.node_count, model.device, tol=1e-8, maxiter=maxiter).solve(A, b, host, precondition)
        cg = DeviceCG(model.node_count, model.device, tol=1e-8, maxiter=maxiter)
        cg.reset_counts()
        cg.solve(A, b, on_device, precondition)
        assert cg.counts() == (info["iterations"], info["converged"])
        assert cg.last_residual() == pytest.approx(info["residual"], rel=1e-9)
        assert np.abs(on_device.numpy() - host.numpy()).max() <= 1e-12 * np.abs(host.numpy()).max()
    assert info["converged"] and 3 < info["iterations"] < 200


def test_the_coarse_inverse_preconditions_as_the_substitutions_do(newton_system):
    """MG-PCG with the coarsest solve by A^-1 (the GPU's default) iterates as with the triangular
    substitutions (the CPU's): same iteration count, same solution to round-off."""
    model, A, b, multigrid = newton_system
    results = []
    for coarse_inverse in (False, True):
        mg = GalerkinMultigrid(model, multigrid.hierarchy, multigrid.options, coarse_inverse=coarse_inverse)
        assert (mg._dense.inverse is not None) == coarse_inverse
        solver = MultigridPCG(model, mg)
        solver.prepare(A)
        solver.reset_counts()
        x = wp.zeros_like(b)
        solver.solve(A, b, x)
        results.append((solver.counts(), x.numpy()))
    (counts0, x0), (counts1, x1) = results
    assert counts0 == counts1 and counts0[1]
    assert np.abs(x1 - x0).max() <= 1e-12 * np.abs(x0).max()


def test_captured_solve_replays_with_new_data_and_counts(newton_system, device):
    """The whole preconditioned solve captured once (capture_while inside), replayed for two
    right-hand sides: each replay iterates as far as its own data needs and matches the
    uncaptured solve."""
    model, A, b, multigrid = newton_system
    solver = MultigridPCG(model, multigrid)
    assert solver.capturable
    rhs = wp.zeros_like(b)
    x = wp.zeros_like(b)
    with wp.ScopedCapture(device=device) as capture:
        solver.reset_counts()
        x.zero_()
        solver.prepare(A)
        solver.solve(A, rhs, x)
    reference = spsl.spsolve(bsr_to_scipy(A).tocsc(), b.numpy().ravel())
    for scale in (1.0, 1e-3):
        rhs.assign(scale * b.numpy())
        wp.capture_launch(capture.graph)
        count, converged = solver.counts()
        direct = wp.zeros_like(b)
        uncaptured = MultigridPCG(model, multigrid)
        uncaptured.reset_counts()
        uncaptured.solve(A, rhs, direct)
        assert converged and (count, True) == uncaptured.counts()
        assert np.abs(x.numpy() - direct.numpy()).max() <= 1e-12 * np.abs(direct.numpy()).max()
        assert np.linalg.norm(x.numpy().ravel() - scale * reference) <= 1e-6 * np.linalg.norm(scale * reference)


def test_device_coarse_solve_matches_lapack_in_a_step(device):
    """A preset-pcg step with the device factorisation equals the LAPACK one to round-off."""
    model = load_scene("hanging_sphere", resolution=2000).build_model(device=device)
    results = []
    for device_coarse in (False, True):
        solver = SolverGalerkinMG(model, grid="50/all", options="pcg", device_coarse=device_coarse)
        a, b = State(model), State(model)
        solver.step(a, b, Control(model), 0.01)
        results.append((b.positions.numpy(), solver.last_linear_iterations))
    (x0, n0), (x1, n1) = results
    assert n0 == n1
    assert np.abs(x1 - x0).max() <= 1e-12 * np.abs(x0).max()


def _pressed_block(device):
    """The block with a sphere 2 mm into its top: a contact step that needs several Newton iterations."""
    model = load_scene("block", resolution=1000).build_model(device=device)
    control = Control(model)
    control.set_tools([Tool("sphere", radius=0.005, position=np.array([0.0, 0.0, 0.005 - 0.002]))])
    return model, control


def test_newton_on_the_device_takes_the_host_loops_steps(device):
    """Newton to its own test (newton_tol) with the stop test in a kernel and a capture_while
    loop, against the host loop: same iteration counts, same states, over a pressing sequence."""
    model, control = _pressed_block(device)
    runs = []
    for on_device in (False, True):
        # Stepped, not replayed: the host loop's test reads the device, which a graph cannot.
        solver = SolverGalerkinMG(model, grid="50/all", options="pcg", newton_iterations=8, newton_tol=1e-7, use_graph=False)
        solver._newton_on_device = on_device
        a, b = State(model), State(model)
        counts = []
        for _ in range(3):
            solver.step(a, b, control, 0.01)
            counts.append((solver.last_newton_iterations, solver.last_linear_iterations))
            a, b = b, a
        runs.append((a.positions.numpy(), counts))
    (x_host, host), (x_dev, dev) = runs
    assert host == dev
    assert max(n for n, _ in host) > 1  # Newton really iterates here
    assert np.abs(x_dev - x_host).max() <= 1e-12 * np.abs(x_host).max()


def test_the_whole_step_captured_with_both_loops_replays_as_stepped(device):
    """One graph holding the Newton loop and, inside it, the CG loop (nested capture_while):
    replayed, it gives the uncaptured step, iteration counts included. Two solvers with the same
    history (the Chebyshev smoother warm-starts its eigenvalue estimate from the last matrix)."""
    model, control = _pressed_block(device)
    results = []
    for captured in (False, True):
        solver = SolverGalerkinMG(model, grid="50/all", options="pcg", newton_iterations=8, newton_tol=1e-7,
                                  use_graph=False)
        start, end = State(model), State(model)
        solver.step(State(model), start, control, 0.01)  # a pressed start
        if captured:
            end.positions.zero_()
            with wp.ScopedCapture(device=device) as capture:
                solver._step(start, end, control, 0.01)
            assert not end.positions.numpy().any()  # recorded, not run
            wp.capture_launch(capture.graph)
        else:
            solver.step(start, end, control, 0.01)
        results.append((end.positions.numpy(), solver.last_newton_iterations, solver.last_linear_iterations))
    (expected, *counts), (x, *replayed) = results
    assert replayed == counts and counts[0] > 1
    assert np.abs(x - expected).max() <= 1e-12 * np.abs(expected).max()


def test_the_default_step_is_replayed_as_a_graph_and_matches_the_launched_one(device):
    """On every device the accurate default records its step once and replays it (on the CPU
    Warp's recorded launch list, one Python call per step): over a pressing sequence it gives
    the kernel-by-kernel step's iteration counts and states, and a new dt records a new graph.
    Not bit for bit: a recorded step repeats what its first run did on the host side too (the
    Chebyshev smoother's power iterations for a fresh eigenvalue estimate, where the launched
    steps warm-start it), so the smoother differs in its last digits and the states by 2e-9 of
    the body's size (measured). 1e-7 is far inside Newton's own test (1e-5 of the size); a
    replay that froze an input (the tool, a matrix) would be off by the step's motion."""
    model, control = _pressed_block(device)
    runs = []
    for use_graph in (True, False):
        solver = SolverGalerkinMG(model, grid="50/all", options="accurate", newton_iterations=10, newton_tol=1e-5, use_graph=use_graph)
        a, b = State(model), State(model)
        counts = []
        for dt in (0.01, 0.01, 0.01, 0.02):
            solver.step(a, b, control, dt)
            counts.append((solver.last_newton_iterations, solver.last_linear_iterations))
            a, b = b, a
        runs.append((a.positions.numpy(), counts, len(solver.graphs)))
    (x_graph, graph_counts, graphs), (x_launched, launched_counts, none) = runs
    assert graphs == 3 and none == 0  # (a -> b), (b -> a) at 0.01 s, and one at 0.02 s
    assert graph_counts == launched_counts and max(n for n, _ in graph_counts) > 1
    assert np.abs(x_graph - x_launched).max() <= 1e-7 * 0.1  # the block is 0.1 m
