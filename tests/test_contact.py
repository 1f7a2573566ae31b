"""Tool contact in the implicit step, the wrench, and the 1 kHz local contact model."""

from dataclasses import replace
import json
import subprocess
import sys

import numpy as np
import pytest

from gfem_sim import build_model, Control, SolverDirect, SolverGalerkinMG, State
from gfem_sim.fem.contact import Tool
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.haptics.rendering import HapticModel, LocalContactModel
from gfem_sim.indentation import hertz_force, indentation_tool
import gfem_sim.mesh as mesh
from gfem_sim.scene.scene import load_scene


def _quarter_block(device, tets):
    """The block scene's quarter x, y >= 0 with symmetry planes (held in their normal component
    only), graded towards the corner where the tool presses: the same problem as the whole
    block at four times the resolution for the cost."""
    block = load_scene("block")
    cells = mesh.cells_for_tet_count(tets, aspect=(0.05, 0.05, 0.1))
    axes = [mesh.graded_axis(0.0, 0.05, cells[0], 0.0, 16.0), mesh.graded_axis(0.0, 0.05, cells[1], 0.0, 16.0),
            mesh.graded_axis(-0.1, 0.0, cells[2], 0.0, 16.0)]
    m = mesh.tensor_box(*axes)
    X = m.vertices
    held = np.zeros((m.node_count, 3), bool)
    held[X[:, 2] < -0.1 + 1e-9] = True
    held[X[:, 0] < 1e-12, 0] = True
    held[X[:, 1] < 1e-12, 1] = True
    return block, build_model(m, block.material, held, (0.0, 0.0, 0.0), device=device)


def _indent(block, model, depths, radius=0.01):
    X, e = model.mesh.vertices, model.mesh.edges
    mid = 0.5 * (X[e[:, 0]] + X[e[:, 1]])
    h = float(np.median(np.linalg.norm(X[e[:, 1]] - X[e[:, 0]], axis=1)[np.linalg.norm(mid, axis=1) < 2 * radius]))
    solver, state, control = SolverDirect(model), State(model), Control(model)
    ratios = []
    for d in depths:  # increasing depths, each solve starting from the last
        control.set_tools([Tool("sphere", radius, 0.0, 100 * block.material.youngs_modulus / h, smoothing=0.05 * h,
                                position=np.array([0.0, 0.0, radius - d]))])
        assert solver.solve_static(state, control, tol=1e-9)["converged"]
        force = 4.0 * solver.contact_wrench(state, control)[0][0][2]  # four quarters
        ratios.append(force / hertz_force(block, radius, d))
    return np.array(ratios)


def test_hertz_indentation_within_15_percent_and_better_when_refined(device):
    """Sphere R = 1 cm into the block (nu = 0.45) at 0.4 to 1 mm: a/R = 0.2 to 0.32 and contact
    radius under 4 % of the block's depth, where Hertz's half-space solution holds. Measured:
    F / F_Hertz = 1.12, 1.08, 1.09, 1.09 at the test resolution (26k tets on the quarter, about
    100k on the whole block) against 1.14 to 1.18 at 10k; the excess is mostly volumetric locking
    of linear tets at nu = 0.45 (1.03 to 1.10 with nu = 0.3)."""
    depths = [0.0004, 0.0006, 0.0008, 0.001]
    fine = _indent(*_quarter_block(device, 25_000), depths)
    coarse = _indent(*_quarter_block(device, 8_000), depths)
    assert np.all(np.abs(fine - 1.0) < 0.15), fine
    assert np.mean(np.abs(fine - 1.0)) < np.mean(np.abs(coarse - 1.0)), (fine, coarse)


def test_cli_reports_force_hertz_and_a_patch_too_coarse():
    """The README's Hertz example at 5k tets instead of the block's 30k (which test_accuracy runs):
    the patch (5.7 mm) spans 2 cells of 2.7 mm, so the run says it cannot be accurate."""
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", "run", "block", "--tool", "sphere", "--tool-radius", "0.01",
                          "--indent", "0.0008", "--static", "--json", "--device", "cpu", "--resolution", "5000"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["static_converged"] and r["hertz_force_n"] == pytest.approx(hertz_force(load_scene("block"), 0.01, 0.0008))
    assert 0.7 < r["force_n"] / r["hertz_force_n"] < 1.6  # 5k tets: coarse, but the right magnitude
    assert r["force_error"] == pytest.approx(r["force_n"] / r["hertz_force_n"] - 1)
    (warning,) = r["warnings"]
    assert "contact patch" in warning and warning in out.stderr


@pytest.fixture(scope="module")
def block(device):
    scene = load_scene("block", resolution="5k")
    return scene, scene.build_model(device)


def test_wrench_is_minus_the_contact_forces_on_the_tissue(block):
    """Newton's third law, checked against the elastic forces: at equilibrium the tissue's
    internal forces balance what the tool pushes on its free nodes."""
    scene, model = block
    solver, state, control = SolverDirect(model), State(model), Control(model)
    tool = indentation_tool(scene, "sphere", 0.01, 0.001)
    tool = replace(tool, position=tool.position + np.array([0.004, -0.003, 0.0]))  # off centre: a torque too
    control.set_tools([tool])
    assert solver.solve_static(state, control, tol=1e-10)["converged"]
    force, torque, node_force = solver.contact_wrench(state, control)
    solver.elastic_energy(state.positions)
    elastic = solver.f_int.numpy()
    free = ~model.fixed_mask
    assert np.allclose(force[0], -node_force.sum(axis=0), rtol=1e-12)
    assert np.allclose(force[0], -elastic[free].sum(axis=0), rtol=1e-6, atol=1e-9 * np.abs(force).max())
    lever = state.positions.numpy() - tool.position
    assert np.allclose(torque[0], -np.cross(lever, node_force).sum(axis=0), atol=1e-3 * np.abs(force).max() * 0.01)


def test_wrench_in_the_tool_frame():
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z
    tool = Tool("capsule", 0.002, 0.01, 1e9, position=np.zeros(3), orientation=q)
    f, t = tool.to_tool_frame([1.0, 0.0, 0.0], [0.0, 0.0, 2.0])
    assert np.allclose(f, [0.0, -1.0, 0.0]) and np.allclose(t, [0.0, 0.0, 2.0])


def test_a_fast_tool_in_and_out_is_stable(block, other_cpu):
    """A 5 mm sphere pressed 4 mm into the block at 1 m/s (over half the tissue's shear wave
    speed, 1.9 m/s) and pulled out at 1 m/s, stepped at 1 kHz with the node's settings (two
    Newton iterations, a 0.5 h contact ramp: simulation.device_tool): no NaN, the tissue comes
    back to rest, and the force stays below what the physics allows. A rigid body striking an
    elastic half-space at v meets at most the plane-wave (water-hammer) pressure rho c_p v over
    its contact area pi a^2, a^2 = 2 R d - d^2, on top of the static force at its depth: 0.46 N +
    0.35 N here; measured peak 0.50 N (the converged solve 0.37 N), also from the initial
    positions another CPU's rounding might give.

    The tool moves 1 mm (0.3 of the elements it meets) per step. At 200 Hz it moved 5 mm, its
    own radius, in one step and landed with its centre on a surface node, whose push direction
    is then 0/0: the one-cycle step's peak was set by solve error and rounding (1.3 to 5.6 N
    across coarse spaces and cycle settings against 0.58 N converged; docs/determinism.md)."""
    from gfem_sim.simulation import device_tool

    scene, model = block
    solver = SolverGalerkinMG(model, grid="50/all", newton_iterations=2)
    dt, v, depth, radius = 0.001, 1.0, 0.004, 0.005
    tool = device_tool(scene, "sphere", radius)
    top = replace(tool, position=tool.position - np.array([0.0, 0.0, 0.01]))  # tip on the top face
    down = list(np.arange(1, round(depth / (v * dt)) + 1) * v * dt)
    path = down + down[::-1][1:] + [0.0, -0.001, -0.002] + [-0.002] * 400  # out, clear, settle 0.4 s
    a, b, control = State(model, positions=other_cpu(model.mesh.vertices)), State(model), Control(model)
    forces = []
    for d in path:
        control.set_tools([replace(top, position=top.position - np.array([0.0, 0.0, d]))])
        solver.step(a, b, control, dt)
        a, b = b, a
        forces.append(np.linalg.norm(solver.contact_wrench(a, control)[0][0]))
    x = a.positions.numpy()
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(forces))
    assert np.abs(x - model.mesh.vertices).max() < 0.02 * depth  # back at rest (measured 1.6e-5 m)
    static, s, c = SolverDirect(model), State(model), Control(model)
    for k in range(1, 9):  # pressed in steps, so each Newton solve starts near its answer
        c.set_tools([replace(top, position=top.position - np.array([0.0, 0.0, depth * k / 8]), smoothing=0.05 * tool.smoothing / 0.5)])
        assert static.solve_static(s, c, tol=1e-9)["converged"]
    f_static = np.linalg.norm(static.contact_wrench(s, c)[0][0])
    m = scene.material
    lam = m.youngs_modulus * m.poisson_ratio / ((1 + m.poisson_ratio) * (1 - 2 * m.poisson_ratio))
    mu = m.youngs_modulus / (2 * (1 + m.poisson_ratio))
    c_p = np.sqrt((lam + 2 * mu) / m.density)
    impact = m.density * c_p * v * np.pi * (2 * radius * depth - depth**2)
    assert max(forces) < f_static + impact, (max(forces), f_static, impact)


def test_local_model_predicts_the_next_step(block):
    """After a step with the tool pressed in, f0 + K dp predicts the force of a full step taken
    with the tool moved by dp (0.1 mm, into the tissue, sideways, out) to within 10 % of
    ||K|| |dp|; the contact penalty alone (tissue frozen) would be several times too stiff.
    (Steps here solve exactly, so the comparison measures the local model, not a cycle's error.)"""
    scene, model = block
    solver = SolverDirect(model)  # Newton to convergence: the steps are the exact backward-Euler steps
    dt = 0.005
    tool = indentation_tool(scene, "sphere", 0.01, 0.0015)
    a, b, control = State(model), State(model), Control(model)
    control.set_tools([tool])
    for _ in range(60):  # settle
        solver.step(a, b, control, dt)
        a, b = b, a
    lm = LocalContactSolver(solver)
    local = lm.stiffness(a, control, dt)  # SolverDirect's default: "direct"
    assert lm.info["method"] == "direct"
    # The multigrid solver (the node's) factorising A gets the same stiffness; its default, pcg,
    # agrees to its tolerance (see the pcg tests below); refining with its own cycle converges
    # slowly on the stiff contact rows (measured 20 % after 32).
    mg = SolverGalerkinMG(model, grid="50/all")
    assert np.allclose(LocalContactSolver(mg).stiffness(a, control, dt, method="direct").stiffness, local.stiffness, rtol=1e-6, atol=1e-9)
    assert np.linalg.norm(LocalContactSolver(mg).stiffness(a, control, dt).stiffness - local.stiffness) < 0.01 * np.linalg.norm(local.stiffness)
    refined = LocalContactSolver(mg).stiffness(a, control, dt, method="refine", refinements=32).stiffness
    assert np.linalg.norm(refined - local.stiffness, 2) < 0.3 * np.linalg.norm(local.stiffness, 2)
    for dp in (np.array([0.0, 0.0, -1e-4]), np.array([1e-4, 0.0, 0.0]), np.array([0.0, 0.0, 1e-4])):
        moved = Control(model)
        moved.set_tools([replace(tool, position=tool.position + dp)])
        solver.step(a, b, moved, dt)
        full = solver.contact_wrench(b, moved)[0][0]
        predicted = local.force + local.stiffness @ dp
        # Error of the rendered force within 10 % of the model's largest response ||K|| |dp|
        # (sideways moves change the force little: a relative test on them would measure noise).
        assert np.linalg.norm(predicted - full) < 0.1 * np.linalg.norm(local.stiffness, 2) * np.linalg.norm(dp), (dp, predicted, full, local.force)
    assert np.allclose(local.stiffness, local.stiffness.T, rtol=0.05, atol=0.02 * np.abs(local.stiffness).max())


def _pressed(block, depth=0.0015, steps=30):
    """The multigrid solver after `steps` steps with a 1 cm sphere `depth` into the block."""
    scene, model = block
    solver = SolverGalerkinMG(model, grid="50/all")
    tool = indentation_tool(scene, "sphere", 0.01, depth)
    a, b, control = State(model), State(model), Control(model)
    control.set_tools([tool])
    for _ in range(steps):
        solver.step(a, b, control, scene.dt)
        a, b = b, a
    return solver, a, b, control, tool, scene.dt


def _relative_error(K, reference):
    return np.linalg.norm(K - reference) / np.linalg.norm(reference)


def test_pcg_local_model_matches_direct(block):
    """The default method (multigrid-preconditioned flexible CG, to a relative residual of 1e-2
    and an estimated stiffness error of 1e-3) against the sparse LU, cold started: measured
    9e-5 (Frobenius, relative) in 4 to 8 iterations per solve at 5k tets; asserted 1 % (the
    haptic target is 5 %). The same from a solver without its own multigrid (SolverDirect,
    method="pcg": it builds a hierarchy)."""
    solver, a, _, control, _, dt = _pressed(block)
    lm = LocalContactSolver(solver)
    direct = lm.stiffness(a, control, dt, method="direct")
    pcg = lm.stiffness(a, control, dt, warm_start=False)
    info = lm.info
    assert info["method"] == "pcg" and info["converged"] and not info["warm_start"], info
    assert info["active_nodes"] > 0 and all(0 < k < lm.max_iterations for k in info["iterations"]), info
    assert all(r <= lm.tol for r in info["residuals"]), info
    assert info["stiffness_error_estimate"] <= 3 * lm.stiffness_tol, info  # the sum of three solves' bounds
    assert _relative_error(pcg.stiffness, direct.stiffness) < 0.01, (pcg.stiffness, direct.stiffness)
    assert np.allclose(pcg.force, direct.force) and np.allclose(pcg.torque, direct.torque)
    # A sphere's contact forces pass through its centre: no torque response, and no torque solves.
    assert np.abs(pcg.torque_stiffness).max() < 1e-9 * np.abs(direct.stiffness).max() * 0.01 and info["torque_iterations"] == []
    other = LocalContactSolver(SolverDirect(block[1])).stiffness(a, control, dt, method="pcg").stiffness
    assert _relative_error(other, direct.stiffness) < 0.01


def test_pcg_torque_stiffness_of_an_off_centre_capsule(block):
    """A capsule's contact forces do not pass through its origin: Kt != 0, and pcg gets it from
    three adjoint solves (measured: K 1e-4, Kt 1e-3 against direct; Kt from the force solves
    alone, without the adjoint correction, was 4 % off)."""
    scene, model = block
    solver = SolverGalerkinMG(model, grid="50/all")
    lm = LocalContactSolver(solver)
    tool = indentation_tool(scene, "capsule", 0.004, 0.001)
    tool = replace(tool, position=tool.position + np.array([0.004, 0.002, 0.0]))
    a, b, control = State(model), State(model), Control(model)
    control.set_tools([tool])
    for _ in range(30):
        solver.step(a, b, control, scene.dt)
        a, b = b, a
    direct = lm.stiffness(a, control, scene.dt, method="direct")
    pcg = lm.stiffness(a, control, scene.dt, warm_start=False)
    info = lm.info
    assert info["converged"] and len(info["torque_iterations"]) == 3 and min(info["torque_iterations"]) > 0, info
    assert np.linalg.norm(direct.torque_stiffness) > 1e-3 * np.linalg.norm(direct.stiffness) * tool.radius
    assert _relative_error(pcg.stiffness, direct.stiffness) < 0.01
    assert _relative_error(pcg.torque_stiffness, direct.torque_stiffness) < 0.01


def test_pcg_warm_start_needs_fewer_iterations(block):
    """A step later, with the tool 0.02 mm deeper, the solves started from the previous call's
    solutions converge in fewer iterations than from zero (measured 2, 2, 2 against 5, 4, 8),
    to the same accuracy."""
    solver, a, b, control, tool, dt = _pressed(block)
    lm = LocalContactSolver(solver)
    lm.stiffness(a, control, dt)
    moved = Control(block[1])
    moved.set_tools([replace(tool, position=tool.position - np.array([0.0, 0.0, 2e-5]))])
    solver.step(a, b, moved, dt)
    warm = lm.stiffness(b, moved, dt)
    warm_info = lm.info
    cold = lm.stiffness(b, moved, dt, warm_start=False)
    cold_info = lm.info
    direct = lm.stiffness(b, moved, dt, method="direct")
    assert warm_info["warm_start"] and not cold_info["warm_start"]
    assert warm_info["converged"] and cold_info["converged"]
    assert sum(warm_info["iterations"]) < sum(cold_info["iterations"]), (warm_info, cold_info)
    assert _relative_error(warm.stiffness, direct.stiffness) < 0.01
    assert _relative_error(cold.stiffness, direct.stiffness) < 0.01


def test_pcg_reports_when_it_stops_at_the_cap(block, caplog):
    """At the iteration cap the model is still returned (finite, but here 50 % off) and the
    info says it did not converge (residuals and the error estimate above their tolerances),
    and the log warns; the next call converges again."""
    solver, a, _, control, _, dt = _pressed(block)
    lm = LocalContactSolver(solver)
    with caplog.at_level("WARNING", logger="gfem"):
        capped = lm.stiffness(a, control, dt, warm_start=False, max_iterations=1)
    info = lm.info
    assert not info["converged"] and info["iterations"] == [1, 1, 1], info
    assert any(r > lm.tol for r in info["residuals"])
    assert info["stiffness_error_estimate"] > lm.stiffness_tol
    assert np.all(np.isfinite(capped.stiffness)) and "did not meet its tolerances" in caplog.text
    lm.stiffness(a, control, dt)
    assert lm.info["converged"]


def test_local_model_without_contact_solves_nothing(block, monkeypatch):
    scene, model = block
    solver = SolverGalerkinMG(model, grid="50/all")
    lm = LocalContactSolver(solver)
    state, control = State(model), Control(model)
    control.set_tools([indentation_tool(scene, "sphere", 0.01, -0.001)])  # 1 mm above the surface
    monkeypatch.setattr(solver, "assemble_system", lambda *args, **kwargs: pytest.fail("assembled without contact"))
    local = lm.stiffness(state, control, scene.dt)
    assert np.all(local.stiffness == 0.0) and np.all(local.torque_stiffness == 0.0) and np.all(local.force == 0.0)
    assert lm.info["active_nodes"] == 0 and lm.info["iterations"] == [0, 0, 0]


def _contact_model(x0, K=-100.0):
    """A wall at z = 0: force 100 N/m times the depth below it."""
    depth = max(-x0[2], 0.0)
    return LocalContactModel(position=np.array(x0, float), force=np.array([0.0, 0.0, -K * depth]), torque=np.zeros(3),
                             stiffness=(K if depth > 0 else 0.0) * np.eye(3), torque_stiffness=np.zeros((3, 3)))


def _drive(h, path, update_every=5):
    """Move the tool along `path`, refreshing the model every few ticks (like a 200 Hz sim under a
    1 kHz device); returns the forces and the energy delivered to the hand (zero-order hold)."""
    forces, delivered, prev = [], 0.0, None
    for k, x in enumerate(path):
        if k % update_every == 0:
            h.update(_contact_model(x))
        f, _ = h.force(x)
        if prev is not None:
            delivered += prev[0] @ (x - prev[1])
        prev = (f, x)
        forces.append(f)
    return np.array(forces), delivered


def test_haptic_model_is_a_passive_clamped_spring():
    h = HapticModel(max_force=0.5, max_extrapolation=0.005)
    h.update(_contact_model(np.array([0.0, 0.0, -0.001])))
    assert np.allclose(h.force([0.0, 0.0, -0.002])[0], [0.0, 0.0, 0.2])  # f0 + K dx: deeper, harder
    assert np.linalg.norm(h.force([0.0, 0.0, -0.1])[0]) <= 0.5 + 1e-12  # capped, extrapolation limited
    # In, out, and around: the hand never gets back more energy than it put in, and the force
    # never pulls towards the wall.
    t = np.linspace(0.0, 1.0, 2000)
    path = np.stack([0.002 * np.sin(6 * t), 0.002 * np.cos(5 * t), -0.003 * np.sin(np.pi * t) + 0.0005], axis=1)
    h = HapticModel()
    forces, delivered = _drive(h, path)
    assert np.all(forces[:, 2] >= -1e-12)  # the model updates keep up here: the controller never acts
    assert delivered <= 1e-12, delivered
    assert np.allclose(forces[-1], 0.0)  # out of contact at the end


def test_passivity_controller_removes_energy_created_by_model_updates():
    """Model updates that lag the motion (the sim sees the tool late) pump energy into the hand on
    fast in-out strokes; the observer/controller damps it, with a bounded damper (no spikes) and
    one tick of delay: measured 98 % of the pumped energy removed (2.2e-3 J -> 4e-5 J)."""
    t = np.linspace(0.0, 1.0, 400)
    path = np.stack([np.zeros_like(t), np.zeros_like(t), -0.004 * np.abs(np.sin(8 * np.pi * t))], axis=1)
    free_running = HapticModel(max_force=100.0)
    free_running._energy = np.inf  # observer disabled: what the model alone would do
    _, pumped = _drive(free_running, path, update_every=20)
    h = HapticModel(max_force=100.0)
    forces, delivered = _drive(h, path, update_every=20)
    assert pumped > 0.0  # the lagging model alone creates energy here
    assert delivered <= 0.05 * pumped and h.dissipated > 0.0
    assert np.abs(forces).max() < 2.0 * 0.4  # the damping never spikes (model peak: 0.4 N)


def test_non_finite_model_fades_out():
    h = HapticModel(fade_time=0.01)
    h.update(_contact_model(np.array([0.0, 0.0, -0.001])))
    f0, _ = h.force([0.0, 0.0, -0.001])
    bad = _contact_model(np.array([0.0, 0.0, -0.001]))
    bad.force = np.array([np.nan, 0.0, 0.0])
    h.update(bad)
    forces = [np.linalg.norm(h.force([0.0, 0.0, -0.001], dt=0.001)[0]) for _ in range(15)]
    assert np.all(np.isfinite(forces)) and forces[0] <= np.linalg.norm(f0) + 1e-12 and forces[-1] == 0.0


@pytest.mark.skipif(not __import__("warp").is_cuda_available(), reason="needs a CUDA device; CI has none (run on the H100 with the GPU job)")
@pytest.mark.parametrize("cut", [False, True])
def test_node_step_on_cuda_matches_cpu(cut):
    """The node's step in contact on cuda (captured step and contact V-cycle, pinned host
    copies, checks reduced on the device) renders the CPU's force and local model: the force to
    1e-8 of its peak (float64; only the order of atomic sums differs), the stiffness to twice the
    pcg's stiffness tolerance (each device's is within it of the exact one). With `cut`, a 4 cm
    line is cut 1.5 cm beside the tool at step 15, in contact: the same edges on both devices,
    the hierarchy reassigned and the graphs re-made on each."""
    from gfem_sim import motions
    from gfem_sim.simulation import Simulation, device_tool

    scene = load_scene("block", resolution=2000)
    runs = {}
    for dev in ("cpu", "cuda:0"):
        sim = Simulation(scene, dev, tool=device_tool(scene, "sphere", 0.005, 0.5), solver_overrides={"newton_iterations": 2}, dt=0.02)
        forces, stiffness, cut_edges = [], [], 0
        for k in range(30):  # into contact (from 0.4 s) and 3 mm down
            sim.set_tool_pose(motions.position("palpate", 0.02 * (k + 1)), [0.0, 0.0, 0.0, 1.0])
            if cut and k == 15:
                sim.cut([[-0.02, 0.015, 0.001], [0.02, 0.015, 0.001]])
            report = sim.step()
            assert not report.rolled_back
            cut_edges += report.cut_edges
            forces.append(report.force)
            stiffness.append(sim.local_model.stiffness)
        runs[dev] = np.array(forces), np.array(stiffness), sim.local_solver.stiffness_tol, cut_edges
    (f_cpu, k_cpu, tol, cut_cpu), (f_gpu, k_gpu, _, cut_gpu) = runs["cpu"], runs["cuda:0"]
    assert cut_gpu == cut_cpu and (cut_cpu > 0) == cut
    assert np.abs(f_cpu[:, 2]).max() > 0.05  # in contact
    assert np.abs(f_gpu - f_cpu).max() <= 1e-8 * np.abs(f_cpu).max()
    touching = np.abs(k_cpu).reshape(len(k_cpu), -1).max(axis=1) > 0
    assert touching.sum() >= 10
    for a, b in zip(k_gpu[touching], k_cpu[touching]):
        assert np.linalg.norm(a - b) <= 2 * tol * np.linalg.norm(b)


def test_a_held_tool_feels_no_jump_when_the_simulation_lags():
    """Holding the tool still, successive steps' forces swing (0.31 -> 1.6 -> 0.1 N: a lagging,
    unconverged simulation, as measured under load): each new model is crossed over to in one
    step's time, so the force changes per haptic tick by at most 1/10 of the swing (10 ticks per
    step at 100 Hz / 1 kHz). Without the crossover it jumps by the whole swing."""
    x = np.array([0.0, 0.0, -0.003])
    swings = [0.31, 1.6, 0.1, 0.31, 1.2]

    def run(h):
        forces = []
        for k, f0 in enumerate(swings):
            m = _contact_model(x)
            m.force, m.time = np.array([0.0, 0.0, f0]), 0.01 * k
            h.update(m)
            forces += [h.force(x, dt=1e-3)[0][2] for _ in range(10)]
        return np.array(forces)

    blended = run(HapticModel())
    largest = max(abs(b - a) for a, b in zip(swings, swings[1:]))
    assert np.abs(np.diff(blended)).max() <= largest / 10 + 1e-12
    assert blended[-1] == pytest.approx(swings[-1])  # it gets there within the step
    assert np.abs(np.diff(run(HapticModel(blend_time=0.0)))).max() == pytest.approx(largest)


def test_a_stale_model_fades_and_a_new_one_ramps_in():
    """No new model for longer than stale_time (the simulation stalled): the held force fades to
    zero over fade_time, never jumping; when models come again the force ramps back in."""
    x = np.array([0.0, 0.0, -0.003])
    h = HapticModel(stale_time=0.1, fade_time=0.05)
    h.update(_contact_model(x))
    f0 = h.force(x)[0][2]
    forces = np.array([h.force(x, dt=1e-3)[0][2] for _ in range(200)])
    assert np.all(forces[:98] == f0)  # fresh until 0.1 s of haptic time
    assert np.abs(np.diff(forces)).max() <= f0 / 50 + 1e-12  # 50 ticks of fade
    assert forces[-1] == 0.0
    h.update(_contact_model(x))
    back = np.array([h.force(x, dt=1e-3)[0][2] for _ in range(60)])
    assert np.abs(np.diff(np.concatenate([[0.0], back]))).max() <= f0 / 50 + 1e-12 and back[-1] == pytest.approx(f0)


def test_the_local_model_reuses_the_steps_preconditioner_and_gets_the_same_stiffness(block, monkeypatch):
    """With the accurate default (its V-cycle is the local model's kind: Chebyshev), the local
    model preconditions with the step's V-cycle as the step's last Newton iteration prepared it,
    instead of preparing one for the end-of-step matrix (7-9 ms of a 1k-tet node step on the
    2-core CPU, docs/node.md). A preconditioner changes how fast CG converges, not what to: the
    stiffness is the prepared path's and the direct solve's to within the solves' tolerances
    (asserted 1 %, as the pcg test above; measured below 1e-3)."""
    scene, model = block
    solver = scene.make_solver(model)  # preset accurate
    tool = indentation_tool(scene, "sphere", 0.01, 0.0015)
    a, b, control = State(model), State(model), Control(model)
    control.set_tools([tool])
    for _ in range(10):
        solver.step(a, b, control, scene.dt)
        a, b = b, a
    mg = solver.linear.multigrid
    prepares = []
    original = type(mg).prepare
    monkeypatch.setattr(type(mg), "prepare", lambda self, A: (prepares.append(self), original(self, A))[1])
    reused = LocalContactSolver(solver)
    K_reused = reused.stiffness(a, control, scene.dt, warm_start=False).stiffness
    assert reused.info["converged"] and mg not in prepares, "the step's V-cycle, not prepared again"
    fresh = LocalContactSolver(solver)
    fresh.reuse_step_preconditioner = False
    K_fresh = fresh.stiffness(a, control, scene.dt, warm_start=False).stiffness
    assert mg in prepares
    direct = LocalContactSolver(solver).stiffness(a, control, scene.dt, method="direct").stiffness
    assert _relative_error(K_reused, direct) < 0.01 and _relative_error(K_fresh, direct) < 0.01, (K_reused, K_fresh, direct)
