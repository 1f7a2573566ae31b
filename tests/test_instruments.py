"""Several instruments in one simulation (gfem_sim/instruments.py): the grasper holds a flap by
friction and lets it go, two instruments pressing one body each get their own force, and bad
instrument input is refused naming what is wrong.

Every physics test here steps with Newton to convergence (SolverDirect, newton_tol 1e-8 of the
body's size, iteration cap never reached: asserted), so the tolerances are the model's, not an
approximate solve's."""

from dataclasses import replace

import numpy as np
import pytest

import gfem_sim
from gfem_sim import Control, GfemError
from gfem_sim.instruments import Instrument
from gfem_sim.simulation import device_tool, Simulation

NEWTON_CAP = 100
CONVERGED = {"name": "direct", "newton_tol": 1e-8, "newton_iterations": NEWTON_CAP}

# The grasp: jaws of radius R and length L hinged S_C before the flap's middle (along x), their
# axes 2 mm below its free edge; closed to a 1.8 mm gap at the flap's middle (3 mm thick: 40 %
# squeezed there, the jaws being a wedge: 60 % at the near side, 8 % at the far side).
R, L, S_C, GAP, BITE = 0.0015, 0.04, 0.028, 0.0018, 0.002
CLOSED = 2.0 * np.arcsin((GAP + 2.0 * R) / (2.0 * S_C))
OPEN = 2.0 * np.arcsin((0.003 + 2.0 * R + 0.001) / (2.0 * (S_C - 0.003)))  # 1 mm clear of the near side
SIDEWAYS = np.array([-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])  # instrument z (the jaws' opening) along world y
HINGE = np.array([-S_C, 0.0, -BITE])
LIFT = 0.005
DT = 0.02


def _grasp_run(mu):
    """Close the jaws on the flap's edge (8 steps), lift 5 mm (10 steps), hold (4), open the jaws
    (3) and wait (10). Returns the simulation and what the test reads at each phase's end."""
    device = gfem_sim.init("cpu")
    scene = gfem_sim.load_scene("flap")
    scene = replace(scene, material=replace(scene.material, friction=mu))
    jaw = replace(device_tool(scene, "capsule", R), position=HINGE, orientation=SIDEWAYS)
    grasper = Instrument("grasper", "grasper", jaw, jaw_length=L, max_jaw_angle=0.6)
    sim = Simulation(scene, device, instruments=[grasper], dt=DT, solver_overrides=CONVERGED)
    newton, out = [], {}

    def steps(count, pose, jaw_angle):
        for k in range(count):
            sim.set_tool_pose(pose(k), SIDEWAYS, "grasper")
            sim.set_jaw(jaw_angle(k), "grasper")
            report = sim.step()
            newton.append(sim.solver.last_newton_iterations)
            assert not report.rolled_back
        return report

    steps(8, lambda k: HINGE, lambda k: OPEN + (CLOSED - OPEN) * (k + 1) / 8)
    _, _, node_force = sim.solver.contact_wrench(sim.state, sim.control)
    out["held"] = np.flatnonzero(np.abs(node_force).max(axis=1) > 0.0)  # the nodes between the jaws
    out["closed"] = sim.positions().copy()
    lifted = HINGE + np.array([0.0, 0.0, LIFT])
    steps(10, lambda k: HINGE + np.array([0.0, 0.0, LIFT * (k + 1) / 10]), lambda k: CLOSED)
    report = steps(4, lambda k: lifted, lambda k: CLOSED)
    out["lifted"], out["wrench"] = sim.positions().copy(), report.instruments["grasper"]
    force, _, node_force = sim.solver.contact_wrench(sim.state, sim.control)
    out["tool_forces"], out["node_force"] = force, node_force
    steps(3, lambda k: lifted, lambda k: CLOSED + (OPEN - CLOSED) * (k + 1) / 3)
    steps(10, lambda k: lifted, lambda k: OPEN)
    out["released"] = sim.positions().copy()
    out["newton"] = newton
    return sim, out


@pytest.fixture(scope="module")
def grasps():
    return {mu: _grasp_run(mu) for mu in (0.8, 0.0)}


def test_a_grasped_flap_follows_the_lift_pulls_back_and_springs_back_on_release(grasps):
    """mu 0.8: the nodes between the closed jaws follow the 5 mm lift within 10 % (they stick:
    the tangential load stays below mu times the squeeze; measured 0.99, 0.96 to 1.0). The
    wrench pulls the grasper back down with the flap's tension: a bar stretched by the lift over
    its free length (40 mm less the 2 mm above the jaws' axes), E A dz / l within 20 % (the
    free length is uncertain by the jaws' contact width, 4 %, and the neo-Hookean flap at 13 %
    stretch is 8 % softer than the linear bar; measured 0.87), and it is minus the sum of the
    contact forces (normal and friction) on the nodes, both jaws together (1e-9: only the order
    of the sums differs). Once the jaws open the flap springs back: 0.2 s later no node is
    higher or lower than at rest by 10 % of the lift (measured 1 %); it still sways sideways
    in its bending mode, which backward Euler at 20 ms damps slowly (measured 9 % of the lift)."""
    sim, out = grasps[0.8]
    assert max(out["newton"]) < NEWTON_CAP
    held = out["held"]
    assert held.size >= 10
    dz = (out["lifted"] - out["closed"])[held, 2]
    assert abs(dz.mean() - LIFT) < 0.1 * LIFT, dz.mean() / LIFT
    mat = sim.scene.material
    X = sim.model.mesh.vertices
    area = np.ptp(X[:, 0]) * np.ptp(X[:, 1])
    bar = mat.youngs_modulus * area * dz.mean() / (np.ptp(X[:, 2]) - BITE)
    force = out["wrench"].force
    assert force[2] < 0.0 and abs(-force[2] / bar - 1.0) < 0.2, (force, bar)
    assert np.abs(force[:2]).max() < 0.05 * -force[2]
    total = out["tool_forces"].sum(axis=0)
    assert np.allclose(total, force, rtol=0, atol=1e-12)
    assert np.allclose(force, -out["node_force"].sum(axis=0), rtol=0, atol=1e-9 * np.linalg.norm(force))
    back = out["released"] - X
    assert np.abs(back[:, 2]).max() < 0.1 * LIFT, np.abs(back[:, 2]).max() / LIFT
    assert np.abs(back).max() < 0.2 * LIFT  # it sways a little (its bending mode, lightly damped)


def test_without_friction_the_same_grasp_slips(grasps):
    """mu 0: the same jaws, squeeze and lift, but nothing holds the flap along the jaws: the
    nodes that were between them stay behind (measured -11 %: the wedge of the jaws squeezes
    them down and out) and the jaws come away with no pull on them."""
    sim, out = grasps[0.0]
    assert max(out["newton"]) < NEWTON_CAP
    dz = (out["lifted"] - out["closed"])[out["held"], 2]
    assert dz.mean() < 0.3 * LIFT, dz.mean() / LIFT
    held_force = grasps[0.8][1]["wrench"].force
    assert np.linalg.norm(out["wrench"].force) < 0.1 * np.linalg.norm(held_force)


def test_two_instruments_pressing_one_body_each_get_their_own_force():
    """Two 1 cm spheres pressed 2 and 4 mm into the block, 24 mm apart, stepped together: each
    instrument's wrench is minus the sum of its own contact forces on the nodes (third law; the
    contact forces of one sphere, evaluated alone, at the same positions), and those nodes'
    contact forces are what the body's inertia and elastic forces balance there (converged
    Newton: to 1e-6 of the force; measured 1e-13). The deeper sphere gets the larger force, both
    push up."""
    device = gfem_sim.init("cpu")
    scene = gfem_sim.load_scene("block", resolution=5000)
    spheres = [Instrument(name, "sphere", device_tool(scene, "sphere", 0.01)) for name in ("left", "right")]
    sim = Simulation(scene, device, instruments=spheres, dt=DT, solver_overrides=CONVERGED)
    top = scene.mesh.bounds[1][2]
    depth = {"left": 0.002, "right": 0.004}
    centre = {"left": np.array([-0.012, 0.0, 0.0]), "right": np.array([0.012, 0.0, 0.0])}
    for k in range(6):
        for name in ("left", "right"):
            z = top + 0.01 - depth[name] * min(1.0, (k + 1) / 4)
            sim.set_tool_pose(centre[name] + np.array([0.0, 0.0, z]), [0.0, 0.0, 0.0, 1.0], name)
        v0 = sim.state.velocities.numpy().copy()
        report = sim.step()
        assert sim.solver.last_newton_iterations < NEWTON_CAP
    x1, v1 = sim.state.numpy()
    sim.solver.elastic_energy(sim.state.positions)
    balance = sim.model.mass_host[:, None] * (v1 - v0) / DT + sim.solver.f_int.numpy()  # = the contact force on each free node
    free = ~sim.model.fixed_mask
    forces = {}
    for k, name in enumerate(("left", "right")):
        alone = Control(sim.model)
        alone.set_tools([sim.control.tools[k]])
        _, _, own = sim.solver.contact_wrench(sim.state, alone)
        touching = (np.abs(own).max(axis=1) > 0.0) & free
        force = report.instruments[name].force
        assert touching.sum() >= 3, touching.sum()
        assert np.allclose(force, -own.sum(axis=0), rtol=0, atol=1e-9 * np.linalg.norm(force))
        assert np.allclose(force, -balance[touching].sum(axis=0), rtol=0, atol=1e-6 * np.linalg.norm(force)), \
            (name, force, -balance[touching].sum(axis=0))
        forces[name] = force
    assert 0.0 < forces["left"][2] < forces["right"][2]
    assert np.array_equal(report.force, forces["left"])  # the first instrument is "the tool"


def test_bad_instrument_input_is_refused_naming_it():
    device = gfem_sim.init("cpu")
    scene = gfem_sim.load_scene("block", resolution=1000)
    tool = device_tool(scene)
    grasper = Instrument("grasper", "grasper", replace(tool, shape="capsule", half_length=0.01), max_jaw_angle=0.8)
    sim = Simulation(scene, device, instruments=[Instrument("probe", "sphere", tool), grasper])
    with pytest.raises(GfemError, match=r"unknown instrument 'scalpel'; instruments: probe, grasper"):
        sim.set_tool_pose([0.0, 0.0, 0.01], [0.0, 0.0, 0.0, 1.0], "scalpel")
    with pytest.raises(GfemError, match=r"grasper: jaw angle is 0.9 rad; allowed 0 \(closed\) to max_jaw_angle 0.8"):
        sim.set_jaw(0.9, "grasper")
    for bad in (-0.1, float("nan")):
        with pytest.raises(GfemError, match="jaw angle"):
            sim.set_jaw(bad, "grasper")
    with pytest.raises(GfemError, match="probe is a sphere: only a grasper has a jaw"):
        sim.set_jaw(0.1, "probe")
    with pytest.raises(GfemError, match="are 10 rigid tools .a grasper is two.; a step holds at most 8"):
        Simulation(scene, device, instruments=[replace(grasper, name=f"g{k}") for k in range(5)])
    with pytest.raises(GfemError, match="listed twice"):
        Simulation(scene, device, instruments=[Instrument("a", "sphere", tool), Instrument("a", "sphere", tool)])
    for name in ("", "2nd", "left/arm", "über"):
        with pytest.raises(GfemError, match="instrument name"):
            Instrument(name, "sphere", tool)
    with pytest.raises(GfemError, match="shape is 'hook'"):
        Instrument("a", "hook", tool)


def test_grasper_jaws_are_posed_from_the_hinge_and_the_angle(rng):
    """The jaws of a grasper turned and moved: each jaw's capsule runs from the hinge to
    hinge + R L (cos(theta/2), 0, +-sin(theta/2)) (its end points from its pose and half
    length), and an instrument's torque about its origin is its tools' torques plus their
    forces' moments (against the direct sum over contact points)."""
    from gfem_sim.fem.contact import quaternion_to_matrix, Tool
    from gfem_sim.instruments import combine_wrenches, quaternion_multiply

    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b = rng.normal(size=4), rng.normal(size=4)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    assert np.allclose(quaternion_to_matrix(quaternion_multiply(a, b)), quaternion_to_matrix(a) @ quaternion_to_matrix(b))
    hinge, theta, length = np.array([0.01, -0.02, 0.03]), 0.7, 0.02
    g = Instrument("g", "grasper", Tool("capsule", 0.002, 0.01), jaw_length=length, max_jaw_angle=1.0)
    jaws = g.tools(hinge, q, g.check_jaw(theta))
    R = quaternion_to_matrix(q)
    for jaw, s in zip(jaws, (1.0, -1.0)):
        axis = jaw.rotation[:, 0]
        assert jaw.shape == "capsule" and jaw.half_length == 0.5 * length
        assert np.allclose(jaw.position - jaw.half_length * axis, hinge, atol=1e-15)
        tip = hinge + R @ (length * np.array([np.cos(0.5 * theta), 0.0, s * np.sin(0.5 * theta)]))
        assert np.allclose(jaw.position + jaw.half_length * axis, tip, atol=1e-15)
    assert np.allclose(g.tools(hinge, q)[0].rotation, g.tools(hinge, q, 1.0)[0].rotation)  # no jaw: fully open
    f, points = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    torque_k = np.cross(points - np.array([t.position for t in jaws]), f)  # each about its tool's origin
    force, torque = combine_wrenches(f, torque_k, jaws, hinge)
    assert np.allclose(force, f.sum(axis=0)) and np.allclose(torque, np.cross(points - hinge, f).sum(axis=0))
