"""Graph-based FEM fracture and cutting (paper sec. 3.1): stress-driven damage, cuts, handles
that follow cracks, and the Charpy and steak scenes."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gfem_sim import build_model, Control, Material, SolverDirect, SolverGalerkinMG, State
from gfem_sim.fem.fracture import cut_polyline, cut_swept_segment
import gfem_sim.mesh as mesh
from gfem_sim.metrics import pieces
from gfem_sim.scene.scene import load_scene
from gfem_sim.visual import build_visual_surface


def _bar(device, strength=None, cells=(12, 3, 3), radius=0.0):
    m = mesh.box((0.12, 0.03, 0.03), cells, origin=(0.0, -0.015, -0.015))
    x = m.vertices[:, 0]
    ends = (x < 1e-9) | (x > 0.12 - 1e-9)
    mat = Material("neohookean", 1.0e5, 0.3, 1000.0, tensile_strength=strength)
    model = build_model(m, mat, ends, gravity=(0.0, 0.0, 0.0), device=device, fracture_radius=radius)
    return model, x > 0.12 - 1e-9


def _pull(model, right, speed, steps, solver=None, dt=0.01):
    control = Control(model)
    v = np.zeros((model.node_count, 3))
    v[right, 0] = speed
    control.set_fixed_velocity(v)
    solver = solver or SolverDirect(model, newton_iterations=8)
    a, b = State(model), State(model)
    for _ in range(steps):
        solver.step(a, b, control, dt)
        a, b = b, a
    return a, solver


def test_stress_below_strength_breaks_nothing_above_breaks_and_never_heals(device):
    model, right = _bar(device, strength=2.0e4)
    # 5 % stretch: stress ~ E * 0.05 = 5e3 Pa, below the strength.
    state, _ = _pull(model, right, 0.06, 10)
    assert state.damaged_edge_count == 0
    # 30 % stretch: far above it.
    state, solver = _pull(model, right, 0.06, 60)
    broken = state.damage.numpy().copy()
    assert broken.sum() > 0
    # Release the pull: the stress falls, the damage stays.
    control = Control(model)
    a, b = state, State(model)
    for _ in range(10):
        solver.step(a, b, control, 0.01)
        a, b = b, a
    assert np.all(a.damage.numpy() >= broken)


def test_larger_averaging_radius_gives_a_more_diffuse_crack(device):
    """A bar with a side notch at mid-length, pulled until the crack has run: with a larger
    averaging support R_d the damaged band around the notch is wider (measured: std of the
    damaged edges' x of 7 mm at R_d = 0 against 31 mm at R_d = 12 mm, 2.4 cells)."""
    width = {}
    base = mesh.box((0.12, 0.03, 0.03), (24, 6, 6), origin=(0.0, -0.015, -0.015))
    centroid = base.vertices[base.tets].mean(axis=1)
    notch = (np.abs(centroid[:, 0] - 0.06) < 0.003) & (centroid[:, 1] < -0.008)
    v, t = mesh.remove_unused_vertices(base.vertices, base.tets[~notch])
    m = mesh.validate(v, t)
    x = m.vertices[:, 0]
    ends, right = (x < 1e-9) | (x > 0.12 - 1e-9), x > 0.12 - 1e-9
    for radius in (0.0, 0.012):
        model = build_model(m, Material("neohookean", 1.0e5, 0.3, 1000.0, tensile_strength=1.2e4), ends,
                            gravity=(0.0, 0.0, 0.0), device=device, fracture_radius=radius)
        control = Control(model)
        vel = np.zeros((model.node_count, 3))
        vel[right, 0] = 0.05
        control.set_fixed_velocity(vel)
        solver = SolverDirect(model, newton_iterations=8)
        a, b = State(model), State(model)
        for _ in range(60):
            solver.step(a, b, control, 0.01)
            a, b = b, a
        d = a.damage.numpy() != 0
        mid = m.vertices[m.edges[d]].mean(axis=1)
        width[radius] = np.std(mid[:, 0])
        if radius == 0.0:
            assert pieces(m, d)[0] == 2  # the sharp crack has run through
    assert width[0.012] > 2.0 * width[0.0], width


def _cut_block(device, material="neohookean"):
    m = mesh.box((0.1, 0.1, 0.1), (6, 6, 6), origin=(-0.05, -0.05, -0.05))
    model = build_model(m, Material(material, 5.0e4, 0.4, 1000.0), m.vertices[:, 2] < -0.05 + 1e-9, device=device)
    return model


def test_a_full_planar_cut_gives_two_watertight_pieces_whose_volumes_add_up(device, other_cpu):
    model = _cut_block(device)
    state = State(model, positions=other_cpu(model.mesh.vertices))
    # A polyline across the block at x = 0.013 (between lattice planes), swept downwards.
    n = cut_polyline(model, state, [[0.013, -0.2, 0.2], [0.013, 0.2, 0.2]], [0.0, 0.0, -1.0], 0.5)
    assert n > 0 and pieces(model.mesh, state.damage.numpy())[0] == 2
    surface = build_visual_surface(model.mesh, state.damage.numpy(), state.cut_parameter.numpy())
    parts = surface.pieces(state.positions.numpy())
    assert len(parts) == 2 and all(p.is_watertight for p in parts)
    total = model.mesh.volumes.sum()
    assert abs(sum(p.volume for p in parts) - total) < 0.01 * total
    expected = sorted([(0.013 + 0.05) * 0.01, (0.05 - 0.013) * 0.01])
    assert np.allclose(sorted(p.volume for p in parts), expected, rtol=0.01)


def test_a_cut_through_a_plane_of_nodes_is_decided_the_same_on_any_cpu(device, other_cpu):
    """A cut along the lattice plane x = 0, on which 49 nodes lie: rounding puts each of them a
    few ulps to one side or the other, differently on each CPU. They belong to the side of the
    cut surface's normal (the band of fracture.CUT_TOLERANCE), so the same edges break from any
    rounding of the positions: two halves of exactly half the volume, no node left hanging.
    (Measured before the band: 338 edges and 49 loose nodes unrounded, 223-239 edges and one
    piece, the cut not through, under this perturbation.)"""
    model = _cut_block(device)
    line, down = [[0.0, -0.2, 0.2], [0.0, 0.2, 0.2]], [0.0, 0.0, -1.0]
    assert np.count_nonzero(model.mesh.vertices[:, 0] == 0.0) == 49
    exact, state = State(model), State(model, positions=other_cpu(model.mesh.vertices))
    cut_polyline(model, exact, line, down, 0.5)
    cut_polyline(model, state, line, down, 0.5)
    assert np.array_equal(state.damage.numpy(), exact.damage.numpy())
    assert pieces(model.mesh, state.damage.numpy()) == (2, 0)
    parts = build_visual_surface(model.mesh, state.damage.numpy(), state.cut_parameter.numpy()).pieces(state.positions.numpy())
    assert len(parts) == 2 and all(p.is_watertight for p in parts)
    assert np.allclose([p.volume for p in parts], 0.5 * model.mesh.volumes.sum(), rtol=1e-9)


def test_find_and_apply_cut_edges_split_a_cut_into_its_decision_and_its_effect(device):
    """What a session records and a replay applies: the edges found, applied, give the same
    state as the cut itself; applying them again breaks nothing more; bad lists are refused."""
    from gfem_sim.errors import GfemError
    from gfem_sim.fem.fracture import CutEdges, apply_cut_edges, find_cut_edges, swept_polyline_triangles

    model = _cut_block(device)
    cut, replayed = State(model), State(model)
    triangles = swept_polyline_triangles([[0.013, -0.2, 0.2], [0.013, 0.2, 0.2]], [0.0, 0.0, -1.0], 0.5)
    found = find_cut_edges(model, replayed, triangles)
    assert replayed.damaged_edge_count == 0  # finding changes nothing
    assert cut_polyline(model, cut, [[0.013, -0.2, 0.2], [0.013, 0.2, 0.2]], [0.0, 0.0, -1.0], 0.5) == found.edges.size
    assert apply_cut_edges(model, replayed, found) == found.edges.size and apply_cut_edges(model, replayed, found) == 0
    assert np.array_equal(cut.damage.numpy(), replayed.damage.numpy())
    assert np.array_equal(cut.cut_parameter.numpy(), replayed.cut_parameter.numpy(), equal_nan=True)
    with pytest.raises(GfemError, match="edge ids"):
        apply_cut_edges(model, replayed, CutEdges(np.array([model.edge_count]), np.array([0.5])))
    with pytest.raises(GfemError, match="in \\[0, 1\\]"):
        apply_cut_edges(model, replayed, CutEdges(np.array([0]), np.array([1.5])))


def test_a_fully_cut_piece_falls_freely_without_nan(device):
    model = _cut_block(device)
    state = State(model)
    cut_polyline(model, state, [[-0.2, -0.2, 0.013], [0.2, -0.2, 0.013]], [0.0, 1.0, 0.0], 0.5)  # horizontal cut
    top = model.mesh.vertices[:, 2] > 0.013
    solver = SolverGalerkinMG(model, grid="20/all")
    a, b, control = State(model), State(model), Control(model)
    a.assign(state)
    steps, dt = 20, 0.01
    for _ in range(steps):
        solver.step(a, b, control, dt)
        a, b = b, a
    x = a.positions.numpy()
    assert np.all(np.isfinite(x))
    drop = model.mesh.vertices[top, 2].mean() - x[top, 2].mean()
    # Backward Euler free fall: v_k = k g dt, so the drop is g dt^2 k(k+1)/2.
    assert drop == pytest.approx(9.81 * dt * dt * steps * (steps + 1) / 2, rel=0.02)
    assert solver.handle_rebuilds >= 1


def test_blade_sweep_cuts_like_a_polyline(device, other_cpu):
    model = _cut_block(device)
    x0 = other_cpu(model.mesh.vertices)
    a, b = State(model, positions=x0), State(model, positions=x0)
    cut_polyline(model, a, [[0.013, -0.2, 0.2], [0.013, 0.2, 0.2]], [0.0, 0.0, -1.0], 0.5)
    cut_swept_segment(model, b, [0.013, -0.2, 0.2], [0.013, 0.2, 0.2], [0.013, -0.2, -0.3], [0.013, 0.2, -0.3])
    assert np.array_equal(a.damage.numpy(), b.damage.numpy())


@pytest.mark.parametrize("grid", ["20/all", "6/all"])
def test_handles_that_follow_the_crack_let_it_open(device, grid):
    """A block held at its top, cut through horizontally: the lower part must fall freely. With
    the handles split along the cut it does (as in the converged solve); with the original
    handles, those straddling the cut glue the two sides and the part hangs back (measured
    after 20 steps, 20/all and 6/all: 0.2035 and 0.2060 m with, 0.029 and 0.021 m without, free
    fall 0.2060 m). The split fall's shortfall is the one-cycle solve's (20 coarse CG
    iterations), so it depends on the coarse space: -0.9 to -1.1 % with float lengths, whose
    ties chose the handles by rounding (rest positions moved by 1e-12), -1.2 % with exact ties."""
    m = mesh.box((0.1, 0.1, 0.1), (6, 6, 6), origin=(-0.05, -0.05, -0.05))
    drops = {}
    for mode in ("direct", "split", "glued"):
        model = build_model(m, Material("neohookean", 5.0e4, 0.4, 1000.0), m.vertices[:, 2] > 0.05 - 1e-9, device=device)
        cut = State(model)
        cut_polyline(model, cut, [[-0.2, -0.2, 0.013], [0.2, -0.2, 0.013]], [0.0, 1.0, 0.0], 0.5)
        solver = SolverDirect(model) if mode == "direct" else SolverGalerkinMG(model, grid=grid, split_handles=(mode == "split"))
        a, b, control = State(model), State(model), Control(model)
        a.assign(cut)
        for _ in range(20):
            solver.step(a, b, control, 0.01)
            a, b = b, a
        lower = m.vertices[:, 2] < 0.013
        drops[mode] = m.vertices[lower, 2].mean() - a.positions.numpy()[lower, 2].mean()
    free_fall = 9.81 * 0.01**2 * 20 * 21 / 2
    assert drops["direct"] == pytest.approx(free_fall, rel=1e-3)
    assert drops["split"] == pytest.approx(drops["direct"], rel=0.02), drops  # glued: 86 % short
    assert drops["glued"] < 0.5 * drops["direct"], drops


def test_cut_halfway_then_pull_tears_the_rest(device):
    model, right = _bar(device, strength=1.2e4, cells=(16, 4, 4))
    state = State(model)
    cut_polyline(model, state, [[0.0605, -0.1, 0.0], [0.0605, 0.1, 0.0]], [0.0, 0.0, -1.0], 0.3)  # lower half
    assert pieces(model.mesh, state.damage.numpy())[0] == 1
    control = Control(model)
    v = np.zeros((model.node_count, 3))
    v[right, 0] = 0.05
    control.set_fixed_velocity(v)
    solver = SolverDirect(model, newton_iterations=8)
    a, b = state, State(model)
    for _ in range(80):  # the rest tears within ~60 steps (3 mm of pull)
        solver.step(a, b, control, 0.01)
        a, b = b, a
    assert np.all(np.isfinite(a.positions.numpy()))
    assert pieces(model.mesh, a.damage.numpy())[0] == 2


def test_bad_cuts_are_refused(device):
    from gfem_sim.errors import GfemError

    model = _cut_block(device)
    state = State(model)
    with pytest.raises(GfemError, match="at least 2 points"):
        cut_polyline(model, state, [[0, 0, 0]], [0, 0, -1], 0.1)
    with pytest.raises(GfemError, match="direction"):
        cut_polyline(model, state, [[0, 0, 0], [1, 0, 0]], [0, 0, 0], 0.1)
    with pytest.raises(GfemError, match="non-finite"):
        cut_polyline(model, state, [[0, 0, np.nan], [1, 0, 0]], [0, 0, -1], 0.1)


def _gfem(*args):
    return subprocess.run([sys.executable, "-m", "gfem_app.cli", *args], capture_output=True, text=True, timeout=900)


def test_charpy_splits_into_two_pieces_with_a_load_cmod_curve(tmp_path):
    """`gfem run charpy`: the bar splits into two and stays in two to the end of the run (each
    half hangs from its pin; docs/determinism.md), with the load peaking before the split and
    the crack mouth opening."""
    csv = tmp_path / "charpy.csv"
    out = _gfem("run", "charpy", "--json", "--device", "cpu", "--csv", str(csv))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["pieces"] == 2 and result["step_ms_median"] > 0
    data = np.genfromtxt(csv, delimiter=",", names=True)
    split = np.flatnonzero(data["pieces"] >= 2)
    assert split.size, "the bar never split"
    assert np.all(data["pieces"][split[0]:] == 2), "a third piece broke off after the split"
    load, cmod = data["tool0_fz_n"][: split[0] + 1], data["cmod_m"][: split[0] + 1]
    peak = int(np.argmax(load))
    assert load[peak] > 0 and 0 < peak < len(load) - 1
    assert load[-1] < 0.05 * load[peak]  # the load has dropped when the bar splits
    assert cmod[-1] > 10 * cmod[peak // 2]  # the crack mouth opens


def _run_fracture_scene(device, name, positions=None):
    """(pieces after each step, final state) of a fracture scene run as its file says."""
    scene = load_scene(name)
    model = scene.build_model(device)
    solver = scene.make_solver(model)
    a, b, control = State(model, positions=positions), State(model), scene.make_control(model)
    counts = []
    for k in range(scene.steps):
        control.set_tools(scene.tools_at((k + 1) * scene.dt))  # backward Euler: end-of-step pose
        solver.step(a, b, control, scene.dt)
        a, b = b, a
        counts.append(pieces(model.mesh, a.damage.numpy())[0])
    return np.array(counts), a


def test_charpy_splits_the_same_from_positions_another_cpu_might_round(device):
    """The CLI test above runs Charpy as built; this runs it from initial positions moved by
    1e-12 of its size (conftest.perturbed). Measured: the split at step 192 with 184 damaged
    edges both ways (with clamped ends and a one-layer notch: at steps 215-289 or never, then a
    third piece at a step set by rounding)."""
    from conftest import perturbed

    scene = load_scene("charpy")
    counts, state = _run_fracture_scene(device, "charpy", perturbed(scene.mesh.vertices))
    assert np.all(np.isfinite(state.positions.numpy()))
    split = np.flatnonzero(counts >= 2)
    assert split.size and np.all(counts[split[0]:] == 2), counts


def test_export_of_the_cracked_surface_and_tet_mesh(tmp_path):
    import meshio
    import trimesh

    out = _gfem("run", "steak", "--steps", "120", "--json", "--device", "cpu",
                "--export-surface", str(tmp_path / "steak.obj"), "--export-tets", str(tmp_path / "steak.vtu"))
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    surface = trimesh.load(tmp_path / "steak.obj", process=False)
    parts = surface.split(only_watertight=False)
    assert surface.is_watertight and len(parts) >= r["pieces"] == 2
    tets = meshio.read(tmp_path / "steak.vtu")
    assert tets.points.shape[0] == load_scene("steak").mesh.node_count and "damaged_edges" in tets.cell_data


def test_steak_tears_in_two(device, other_cpu):
    scene = load_scene("steak")
    counts, state = _run_fracture_scene(device, "steak", other_cpu(scene.mesh.vertices))
    assert np.all(np.isfinite(state.positions.numpy()))
    assert counts[-1] == 2, counts
