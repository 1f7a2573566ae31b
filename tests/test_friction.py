"""Coulomb friction of the tools in the implicit step (fem/contact.py): the lagged, smoothed
potential, sliding at mu N, sticking below it, mu = 0 unchanged, the wrench's third law, and the
local contact model's tangential stiffness."""

from dataclasses import replace

import numpy as np
import pytest
import warp as wp

from gfem_sim import Control, GfemError, MaterialError, SceneError, SolverDirect, State
from gfem_sim.fem.contact import Tool, ToolData, accumulate_friction
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.indentation import indentation_tool
from gfem_sim.scene.scene import load_scene

RADIUS, DEPTH = 0.02, 0.002  # a 2 cm sphere 2 mm into the block: contact radius a = sqrt(R d) = 6.3 mm
MU = 0.3


@pytest.fixture(scope="module")
def block(device):
    # 5k tets graded towards the top centre: ~2.7 mm elements under the tool, 2.3 per contact radius.
    scene = load_scene("block", resolution=5000)
    return scene, scene.build_model(device)


def _solver(model):
    # Newton to convergence (PSD Hessians: one factorisation per iteration): the steps are the
    # backward-Euler steps of the model, not of an approximate linear solve.
    return SolverDirect(model, project_hessian=True, newton_tol=1e-8)


def _tool(scene, friction, slip_velocity=1.0e-3):
    return replace(indentation_tool(scene, "sphere", RADIUS, 0.0), friction=friction, slip_velocity=slip_velocity)


def _run(model, solver, tool, path, dt, state=None, start=None):
    """Step with the tool's offsets from `tool` along `path` ((k, 3) [m], end-of-step poses, the
    start of each step the previous one's, of the first `start`'s or none: not moving); returns
    the last two states, the control, and the wrench force of every step."""
    a = State(model) if state is None else state
    b, control = State(model), Control(model)
    forces = []
    previous = None if start is None else replace(tool, position=tool.position + start)
    for offset in path:
        moved = replace(tool, position=tool.position + offset)
        control.set_tools([moved], previous=None if previous is None else [previous])
        solver.step(a, b, control, dt)
        a, b = b, a
        forces.append(solver.contact_wrench(a, control, node_forces=False)[0][0])
        previous = moved
    return a, b, control, np.array(forces)


def _press(steps, dt):
    """Offsets pressing DEPTH in over `steps` steps."""
    return [np.array([0.0, 0.0, -DEPTH * min(1.0, k / steps)]) for k in range(1, steps + 1)]


def test_friction_potential_derivatives(device):
    """Gradient and Hessian of the friction potential against central differences, sticking
    (slip below eps_v dt) and sliding, for a tool that moves and turns over the step: the force
    to 1e-6 and the Hessian to 1e-5 of their size (differences at h = 1e-3 eps_v dt: truncation
    ~h^2 |D'''| well below that, rounding ~1e-16 |D| / h far below)."""
    dt, eps_v = 0.01, 1.0e-3
    eps = eps_v * dt
    turn = np.array([0.0, 0.0, np.sin(0.05), np.cos(0.05)])
    tool = Tool("sphere", RADIUS, stiffness=1e8, smoothing=1e-4, position=np.array([0.0, 0.0, RADIUS - 0.001]),
                friction=MU, slip_velocity=eps_v, orientation=turn)
    start = replace(tool, position=tool.position - np.array([3e-5, 1e-5, 0.0]), orientation=np.array([0.0, 0.0, 0.0, 1.0]))
    tools = wp.array([tool.data(start)], dtype=ToolData, device=device)
    x0 = np.array([[0.0008, 0.0005, -0.0005]])
    anchor = tool.position + tool.rotation @ start.rotation.T @ (x0[0] - start.position)
    one = dict(area=wp.array([1e-6], dtype=wp.float64, device=device), fixed=wp.zeros(1, dtype=wp.int32, device=device),
               diag=wp.zeros(1, dtype=wp.int32, device=device))

    def evaluate(x):
        energy = wp.zeros(1, dtype=wp.float64, device=device)
        grad = wp.zeros(1, dtype=wp.vec3d, device=device)
        hess = wp.zeros(1, dtype=wp.mat33d, device=device)
        wp.launch(accumulate_friction, dim=1, inputs=[wp.array(x, dtype=wp.vec3d, device=device), wp.array(x0, dtype=wp.vec3d, device=device),
                                                      one["area"], one["fixed"], one["diag"], tools, 1, dt, 1.0],
                  outputs=[energy, grad, hess], device=device)
        return energy.numpy()[0], grad.numpy()[0], hess.numpy()[0]

    h = 1e-3 * eps
    for slip in (0.3 * eps, 4.0 * eps):  # sticking, sliding
        x = (anchor + slip * np.array([0.6, 0.8, 0.0]))[None]
        e, g, H = evaluate(x)
        assert e > 0.0 and np.linalg.norm(g) > 0.0
        fd_g = np.array([(evaluate(x + h * d)[0] - evaluate(x - h * d)[0]) / (2 * h) for d in np.eye(3)[:, None, :]])
        fd_H = np.stack([(evaluate(x + h * d)[1] - evaluate(x - h * d)[1]) / (2 * h) for d in np.eye(3)[:, None, :]], axis=1)
        assert np.allclose(g, fd_g, atol=1e-6 * np.abs(g).max()), (slip / eps, g, fd_g)
        assert np.allclose(H, fd_H, atol=1e-5 * np.abs(H).max()), (slip / eps, H, fd_H)
        assert np.linalg.eigvalsh(0.5 * (H + H.T)).min() >= -1e-12 * np.abs(H).max()  # PSD


DT, SPEED, DRAG_STEPS = 0.04, 0.01, 12  # 0.4 mm per step (40 eps_v dt: sliding), 4.8 mm in all


@pytest.fixture(scope="module")
def sliding(block):
    """The sphere pressed DEPTH in (3 steps) 2.4 mm off the block's centre, then dragged along x
    at SPEED across it (through the finest elements)."""
    scene, model = block
    solver = _solver(model)
    tool = _tool(scene, MU)
    tool = replace(tool, position=tool.position - np.array([0.5 * SPEED * DT * DRAG_STEPS, 0.0, 0.0]))
    a, _, _, _ = _run(model, solver, tool, _press(3, DT), DT)
    down = np.array([0.0, 0.0, -DEPTH])
    path = [down + np.array([SPEED * DT * k, 0.0, 0.0]) for k in range(1, DRAG_STEPS + 1)]
    a, b, control, forces = _run(model, solver, tool, path, DT, state=a, start=down)
    return solver, a, b, control, forces


def test_sliding_force_is_mu_times_the_normal_force(sliding):
    """Dragged at 1 cm/s, the tissue pulls the tool back with mu times the normal force: the
    tangential force over mu N, averaged over the last half of the drag (2.4 mm, about one
    element under the tool; full sliding is reached after 1.2 mm: Mindlin's slip distance
    3 mu N (2 - nu) / (16 G a) is 0.9 mm), within 10 % of 1. Measured: mean 1.01, 0.97 to 1.12
    step by step: the normal forces' share, which swings as the mesh's nodes pass under the
    sphere (2.7 mm elements, 2.3 per contact radius), averages out over an element; lagging
    mu N from the start of each step errs by N's change per step, under 1 %."""
    solver, a, b, control, forces = sliding
    ratio = -forces[:, 0] / (MU * forces[:, 2])
    late = ratio[DRAG_STEPS // 2:]
    assert forces[-1, 2] > 0.1  # pressed: N about 0.2 N (Hertz 0.19 N)
    assert abs(late.mean() - 1.0) < 0.1, ratio
    assert np.abs(forces[:, 1]).max() < 1e-3 * forces[:, 2].max()  # no sideways force (symmetric about y = 0)


def test_wrench_with_friction_is_minus_the_forces_on_the_nodes(sliding):
    """Newton's third law while sliding: the tool's force is minus the sum of the contact forces
    (normal and friction) on the nodes (1e-9: only the order of the sums differs), and those are
    the forces the step balanced: the tissue's momentum change plus its elastic forces, summed
    over the free nodes (to 1e-5 of the force, measured 2.5e-8: Newton stops at |dv| dt <= 1e-8
    of the body's size, a residual force of about kappa A 1e-9 m per node)."""
    solver, a, b, control, _ = sliding
    model = solver.model
    force, torque, node_force = solver.contact_wrench(a, control)
    assert np.abs(node_force[:, 0]).sum() > 0.1 * np.abs(force[0]).max()  # friction is in it
    assert np.allclose(force[0], -node_force.sum(axis=0), rtol=1e-9, atol=1e-9 * np.abs(force[0]).max())
    x1, v1 = a.numpy()
    _, v0 = b.numpy()
    solver.elastic_energy(a.positions)
    elastic = solver.f_int.numpy()
    free = ~model.fixed_mask
    inertia = model.mass_host[:, None] * (v1 - v0) / DT
    balance = (inertia + elastic)[free].sum(axis=0)  # = the contact forces on the free nodes
    assert np.allclose(-force[0], balance, atol=1e-5 * np.linalg.norm(force[0])), (force[0], balance)
    # The torque about the tool centre: the forces applied on the sphere's surface.
    p = control.tools[0].position
    r = x1 - p
    points = p + RADIUS * r / np.linalg.norm(r, axis=1)[:, None]
    assert np.allclose(torque[0], -np.cross(points - p, node_force).sum(axis=0), atol=1e-9 * np.abs(force[0]).max() * RADIUS)


STICK_DT, STICK_STEPS, SHIFT = 0.01, 4, 0.0002  # 0.2 mm sideways in 40 ms
HOLD_DT, HOLD_STEPS = 0.03, 10  # then held there 0.3 s, until the tissue is at rest


@pytest.fixture(scope="module")
def stuck(block):
    """For mu = MU and 0: pressed DEPTH in, moved SHIFT along x (slip velocity eps_v 0.1 mm/s),
    then held. {mu: (solver, positions before and after the shift, forces of the shift, the
    held state, its control)}."""
    scene, model = block
    runs = {}
    for friction in (MU, 0.0):
        solver = _solver(model)
        tool = _tool(scene, friction, slip_velocity=1.0e-4)
        pressed, _, _, _ = _run(model, solver, tool, _press(3, DT), DT)
        before = pressed.positions.numpy().copy()  # (a view on cpu: the state is stepped on)
        down = np.array([0.0, 0.0, -DEPTH])
        shifted = down + np.array([SHIFT, 0.0, 0.0])
        path = [down + np.array([SHIFT * k / STICK_STEPS, 0.0, 0.0]) for k in range(1, STICK_STEPS + 1)]
        a, _, _, forces = _run(model, solver, tool, path, STICK_DT, state=pressed, start=down)
        after = a.positions.numpy().copy()
        held, _, control, _ = _run(model, solver, tool, [shifted] * HOLD_STEPS, HOLD_DT, state=a, start=shifted)
        runs[friction] = (solver, before, after, forces, held, control)
    return runs


def test_below_the_slip_threshold_the_contact_sticks(stuck):
    """Moved 0.2 mm sideways (a tangential force of 0.31 mu N, as Mindlin's tangential
    stiffness 8 G a / (2 - nu) gives: his stick zone then covers 0.88 a), the nodes in the
    middle of the contact (within a / 2 of the axis) move with the tool: their x displacement
    equals the tool's within 2 % (a sticking node creeps by less than eps_v dt per step, 4 um or
    2 % over the shift; measured 0.997 to 0.999 of the shift). Without friction the same nodes
    stay behind (measured -0.07 to -0.09 of it), so the test tells the two apart."""
    solver, before, after, forces, _, control = stuck[MU]
    assert 0.0 < -forces[-1, 0] < MU * forces[-1, 2]  # below the slip threshold
    p = control.tools[0].position
    a_contact = np.sqrt(RADIUS * DEPTH)
    inside = (np.linalg.norm(after - p, axis=1) < RADIUS) & (np.linalg.norm((after - p)[:, :2], axis=1) < 0.5 * a_contact)
    assert inside.sum() >= 3
    moved = (after - before)[inside, 0]
    assert np.all(np.abs(moved - SHIFT) < 0.02 * SHIFT), moved / SHIFT
    _, before0, after0, _, _, _ = stuck[0.0]
    moved0 = (after0 - before0)[inside, 0]
    assert np.all(moved0 < 0.5 * SHIFT), moved0 / SHIFT


def test_local_model_has_the_sticking_tangential_stiffness(stuck):
    """Held in sticking contact, the local contact model includes friction's tangential
    stiffness: K dp predicts how much a step with the tool moved 5 um sideways changes the force
    over a step with it held (the tissue still rings from the shift: the held steps' force
    drifts by as much as K dp, so the two steps are compared) within 10 % of ||K|| |dp| (test_contact's
    frictionless check), and K_xx is much stiffer than without friction, where the sphere only
    rolls the surface sideways (measured: error 5.5 % of ||K|| |dp|; K_xx -117 N/m against -5.1)."""
    solver, _, _, _, held, control = stuck[MU]
    model = solver.model
    local = LocalContactSolver(solver).stiffness(held, control, HOLD_DT, method="direct")
    tool = control.tools[0]
    dp = np.array([5e-6, 0.0, 0.0])
    forces = []
    for offset in (np.zeros(3), dp):
        moved, b = Control(model), State(model)
        moved.set_tools([replace(tool, position=tool.position + offset)], previous=[tool])
        solver.step(held, b, moved, HOLD_DT)
        forces.append(solver.contact_wrench(b, moved)[0][0])
    s0, _, _, _, held0, c0 = stuck[0.0]
    frictionless = LocalContactSolver(s0).stiffness(held0, c0, HOLD_DT, method="direct")
    assert np.linalg.norm(local.stiffness @ dp - (forces[1] - forces[0])) < 0.1 * np.linalg.norm(local.stiffness, 2) * np.linalg.norm(dp)
    assert -local.stiffness[0, 0] > 2.0 * -frictionless.stiffness[0, 0]


def test_mu_zero_is_the_frictionless_step(block):
    """mu = 0 takes none of friction's paths: the steps with the tool's start poses given are
    bit-for-bit those of the old call without them (which every frictionless test and recorded
    bag uses), and friction's start buffer is never written. And mu -> 0 tends to them: at
    mu = 1e-9 the positions differ by less than 1e-7 m (Newton stops at 1e-9 m, and friction's
    own effect is 1e-9 of mu = 1's, far below; its stick predictor changes only where Newton
    starts)."""
    scene, model = block
    down = np.array([0.0, 0.0, -DEPTH])
    path = _press(2, DT) + [down + np.array([0.0004 * k, 0.0, 0.0]) for k in range(1, 3)]
    runs = {}
    for name, friction, with_start in (("start poses", 0.0, True), ("old call", 0.0, False), ("tiny", 1e-9, True)):
        solver = _solver(model)
        tool = _tool(scene, friction)
        a, b, control = State(model), State(model), Control(model)
        previous, forces = None, []
        for offset in path:
            moved = replace(tool, position=tool.position + offset)
            if with_start:
                control.set_tools([moved], previous=None if previous is None else [previous])
            else:
                control.set_tools([moved])
            solver.step(a, b, control, DT)
            a, b = b, a
            forces.append(solver.contact_wrench(a, control)[0][0])
            previous = moved
        runs[name] = (a.positions.numpy().copy(), np.array(forces), solver.step_start.numpy().copy())
    x, f, start = runs["start poses"]
    assert np.array_equal(x, runs["old call"][0]) and np.array_equal(f, runs["old call"][1])
    assert not start.any() and runs["tiny"][2].any()
    assert np.abs(runs["tiny"][0] - x).max() < 1e-7
    assert np.abs(f[-1, 0]) < 0.05 * f[-1, 2]  # frictionless: little drag on the tool while it moves


def test_scene_sets_mu_and_checks_it(tmp_path):
    """material.friction is the default mu of the scene's tools (and of indentation_tool's, the
    node's); a tool's own friction overrides it; a negative mu is refused naming the field."""
    text = """
mesh: {type: box, size: [0.02, 0.02, 0.01]}
resolution: 200
material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.45, density: 1000.0, friction: 0.4}
tools: [{shape: sphere, radius: 0.005, position: [0.0, 0.0, 0.02]},
        {shape: sphere, radius: 0.005, position: [0.0, 0.0, 0.03], friction: 0.1, slip_velocity: 0.002}]
"""
    path = tmp_path / "rub.yaml"
    path.write_text(text)
    scene = load_scene(path)
    (first, _), (second, _) = scene.tools
    assert first.friction == 0.4 and (second.friction, second.slip_velocity) == (0.1, 0.002)
    assert indentation_tool(scene, "sphere", 0.005, 0.0).friction == 0.4
    path.write_text(text.replace("friction: 0.1", "friction: -0.1"))
    with pytest.raises(SceneError, match=r"tools\[1\]\.friction"):
        load_scene(path)
    path.write_text(text.replace("friction: 0.4", "friction: -1"))
    with pytest.raises(MaterialError, match=r"material\.friction"):
        load_scene(path)
    with pytest.raises(GfemError, match="tool.friction"):
        Tool(friction=float("nan"))
