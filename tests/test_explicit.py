"""The explicit integrator (symplectic Euler, lumped mass) against analytic behaviour: exact
free fall, energy conserved below the CFL limit, blow-up above it; its scene configuration."""

import textwrap

import numpy as np
import pytest

from gfem_sim import SceneError
from gfem_sim.fem.material import Material
import gfem_sim.mesh as meshes
from gfem_sim.model import build_model
from gfem_sim.scene.scene import load_scene
from gfem_sim.scene.solver_options import solver_from_config
from gfem_sim.solvers.explicit import critical_time_step, SolverExplicit, wave_speed
from gfem_sim.solvers.registry import make_solver
from gfem_sim.state import Control, State

TISSUE = Material("neohookean", 1.0e4, 0.45, 1000.0)


def _cube(device, gravity=(0.0, 0.0, 0.0)):
    """A free 10 cm cube of soft tissue, 4^3 Kuhn cells."""
    mesh = meshes.box((0.1, 0.1, 0.1), (4, 4, 4), (-0.05, -0.05, -0.1))
    return build_model(mesh, TISSUE, None, gravity, device=device)


def _run(solver, state, control, dt, steps):
    a, b = state, State(solver.model)
    for _ in range(steps):
        solver.step(a, b, control, dt)
        a, b = b, a
    return a


def _energy(solver, state):
    return sum(solver.energy_terms(state).values())


def test_free_fall_is_exact(device):
    """A free body at rest under gravity has no elastic force, so symplectic Euler is exact
    arithmetic on a constant acceleration: after n steps of h, v = g n h and x = x0 + g h^2
    n (n + 1) / 2 at every node (rounding of 0.1 m coordinates: 1e-15 m; 1e-12 allows for the
    summation order), which tends to g t^2 / 2 as (n + 1) / n. Splitting one step into n
    substeps is the same computation."""
    g = np.array([0.0, 0.0, -9.81])
    model = _cube(device, gravity=g)
    n, h = 50, 1.0e-3
    end = _run(SolverExplicit(model), State(model), Control(model), h, n)
    x, v = end.numpy()
    assert np.allclose(v, g * n * h, rtol=0, atol=1e-12)
    assert np.allclose(x - model.mesh.vertices, g * h * h * n * (n + 1) / 2, rtol=0, atol=1e-12)
    drop = (model.mesh.vertices[:, 2] - x[:, 2]).mean()
    assert drop / (0.5 * 9.81 * (n * h) ** 2) == pytest.approx((n + 1) / n, rel=1e-10)
    split = _run(SolverExplicit(model, substeps=n), State(model), Control(model), n * h, 1)
    assert np.allclose(split.positions.numpy(), x, rtol=0, atol=1e-12)


def test_dirichlet_components_follow_their_velocity(device):
    """Held components move exactly with control.fixed_velocity; free ones are not held."""
    mesh = meshes.box((0.1, 0.1, 0.1), (3, 3, 3))
    held = np.zeros((mesh.node_count, 3), bool)
    bottom = mesh.vertices[:, 2] < 1e-9
    held[bottom, 0] = True  # only x held on the bottom face
    model = build_model(mesh, TISSUE, held, (0.0, 0.0, -9.81), device=device)
    control = Control(model)
    control.set_fixed_velocity([0.01, 0.0, 0.0])
    end = _run(SolverExplicit(model), State(model), control, 1.0e-3, 20)
    x = end.positions.numpy()
    assert np.allclose(x[bottom, 0] - mesh.vertices[bottom, 0], 0.01 * 20e-3, rtol=0, atol=1e-12)
    assert np.all(x[bottom, 2] < mesh.vertices[bottom, 2])  # z is free: it falls


def test_critical_time_step_of_a_regular_tet():
    """h_min / c: a regular tet of edge L has altitude L sqrt(2/3)."""
    L = 0.01
    X = np.array([[0, 0, 0], [L, 0, 0], [L / 2, L * np.sqrt(3) / 2, 0], [L / 2, L * np.sqrt(3) / 6, L * np.sqrt(2.0 / 3.0)]])
    mesh = meshes.TetMesh(X, np.array([[0, 1, 2, 3]]))
    mu, lam = 1.0e4 / (2 * 1.45), 1.0e4 * 0.45 / (1.45 * 0.1)
    assert wave_speed(TISSUE) == pytest.approx(np.sqrt((lam + 2 * mu) / 1000.0))
    assert critical_time_step(mesh, TISSUE) == pytest.approx(L * np.sqrt(2.0 / 3.0) / wave_speed(TISSUE), rel=1e-12)


def _sway(device):
    """A cube clamped at its base, set swaying by a smooth shear velocity of 1 mm/s (strains
    ~1e-4: the linear regime), no gravity."""
    mesh = meshes.box((0.1, 0.1, 0.1), (4, 4, 4), (-0.05, -0.05, -0.1))
    model = build_model(mesh, TISSUE, mesh.vertices[:, 2] < -0.1 + 1e-9, (0.0, 0.0, 0.0), device=device)
    v0 = np.zeros((mesh.node_count, 3))
    v0[:, 0] = 1.0e-3 * np.sin(0.5 * np.pi * (mesh.vertices[:, 2] + 0.1) / 0.1)  # zero at the base
    return model, v0


@pytest.mark.parametrize("fraction,steps,bound", [(0.2, 1500, 0.02), (0.6, 600, 0.05)])
def test_energy_is_conserved_below_the_cfl_limit(device, fraction, steps, bound):
    """Symplectic Euler does not drift: the energy at (x_n, v_n) oscillates about its initial
    value with a relative amplitude of order h omega / 2 (omega the excited modes' frequencies),
    which is small below the CFL limit. Over 1500 steps at 0.2 dt_crit (0.86 s, about four
    periods of the sway) the measured spread was +-0.7 % (bound 2 %); at 0.6 dt_crit, over 1000
    steps, +-2.2 % (bound 5 %): the estimate h_min / c is a safe limit on this mesh (random
    velocities were stable at 0.8 dt_crit and blew up at 1.0)."""
    model, v0 = _sway(device)
    solver = SolverExplicit(model)
    dt = fraction * critical_time_step(model.mesh, TISSUE)
    a, b, control = State(model, velocities=v0), State(model), Control(model)
    e0 = _energy(solver, a)
    energies = []
    for _ in range(steps):
        solver.step(a, b, control, dt)
        a, b = b, a
        energies.append(_energy(solver, a))
    relative = np.array(energies) / e0 - 1.0
    assert np.all(np.isfinite(relative))
    assert np.abs(relative).max() < bound, np.abs(relative).max()


def test_it_blows_up_above_the_cfl_limit(device):
    """At 2 dt_crit the highest mode is amplified every step: the energy of the same sway grows
    by more than 1e6 (or overflows) within 100 steps (measured: non-finite after 10)."""
    model, v0 = _sway(device)
    solver = SolverExplicit(model)
    state = State(model, velocities=v0)
    e0 = _energy(solver, state)
    with np.errstate(all="ignore"):
        end = _run(solver, state, Control(model), 2.0 * critical_time_step(model.mesh, TISSUE), 100)
        energy = _energy(solver, end)
    assert not energy < 1e6 * e0  # NaN counts as blown up


def test_explicit_is_a_scene_solver(device, tmp_path):
    model = _cube(device)
    solver = solver_from_config({"name": "explicit", "substeps": 4}, model)
    assert isinstance(solver, SolverExplicit) and solver.substeps == 4
    assert isinstance(make_solver("explicit", model), SolverExplicit)
    text = textwrap.dedent("""
        name: t
        mesh: {type: box, size: [0.1, 0.1, 0.1]}
        material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.4, density: 1000}
        fixed: [{slab: {axis: z, end: min, thickness: 1.0e-6}}]
        resolution: 600
        solver: {name: explicit, substeps: SUB}
    """)
    path = tmp_path / "scene.yaml"
    path.write_text(text.replace("SUB", "3"))
    scene = load_scene(path)
    assert scene.make_solver(scene.build_model(device)).substeps == 3
    for bad in ("0", "1.5"):
        path.write_text(text.replace("SUB", bad))
        with pytest.raises(SceneError, match="solver.substeps"):
            load_scene(path)
    path.write_text(text.replace("substeps: SUB", "sweeps: 3"))
    with pytest.raises(SceneError, match="sweeps"):
        load_scene(path)
