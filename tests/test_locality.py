"""Locality (the paper's comparison with Kelvinlets, Fig. 11): two parts close in space but far
apart along the body move independently. The `fork` scene's prongs lie one gap (6 mm) apart but
are 40 cm apart through the base; pushing one tip must barely move the other. Geodesic handles
(the paper's) pass; a Euclidean clustering, whose handles straddle the gap, drags the other prong
along and fails, which shows the test can fail.
"""

import textwrap

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components, dijkstra

from gfem_sim import SceneError, SolverError, State
from gfem_sim.linalg.hierarchy import build_hierarchy, rebuild_for_damage
from gfem_sim.scene.scene import load_scene

PUSH_N = 0.05
"""Force [N] on prong A's tip face, out of the fork's plane (+z): it bends A by about 2 cm over
the run (a sculpting push), with no contact between the prongs (they slide past each other)."""
STEPS = 20  # 0.2 s at the scene's dt: the push is well under way, the base has barely flexed yet


@pytest.fixture(scope="module")
def fork(device):
    scene = load_scene("fork")  # the built-in 5k resolution: 6k tets, 1.6k nodes
    return scene, scene.build_model(device=device)


def _parts(scene):
    """Masks of prong A (y < 0) and B (y > 0) beyond the base, and the slot's half-width."""
    X, spec = scene.mesh.vertices, scene.mesh_spec
    prongs = X[:, 0] > spec["base_length"] + 1e-9
    return prongs & (X[:, 1] < 0), prongs & (X[:, 1] > 0), spec["gap"] / 2


def _tip(scene, side):
    X = scene.mesh.vertices
    return (X[:, 0] > X[:, 0].max() - 1e-9) & (side * X[:, 1] > 0)


def test_fork_prongs_meet_only_at_the_base(fork):
    scene, _ = fork
    mesh, spec = scene.mesh, scene.mesh_spec
    X = mesh.vertices
    a, b, half_gap = _parts(scene)
    centroids = X[mesh.tets].mean(axis=1)
    in_slot = (centroids[:, 0] > spec["base_length"]) & (np.abs(centroids[:, 1]) < half_gap)
    assert not in_slot.any(), "tets in the slot"
    assert not (a & (X[:, 1] > -half_gap + 1e-9)).any() and not (b & (X[:, 1] < half_gap - 1e-9)).any()
    e = mesh.edges
    assert not ((a[e[:, 0]] & b[e[:, 1]]) | (b[e[:, 0]] & a[e[:, 1]])).any(), "an edge across the gap"
    # Without the base the prongs fall apart: they are joined only there.
    graph = mesh.node_adjacency.tocoo()
    prongs = a | b
    keep = prongs[graph.row] & prongs[graph.col]
    graph.data, graph.row, graph.col = graph.data[keep], graph.row[keep], graph.col[keep]
    _, label = connected_components(graph, directed=False)
    assert not set(label[a]) & set(label[b])
    # Far apart along the body (at least twice the prong length), one gap apart in space.
    tip_a, tip_b = np.flatnonzero(_tip(scene, -1)), np.flatnonzero(_tip(scene, +1))
    along = dijkstra(mesh.node_adjacency, directed=False, indices=tip_a).min(axis=0)[tip_b].min()
    across = np.linalg.norm(X[tip_a][:, None] - X[tip_b][None], axis=2).min()
    assert along > 2 * spec["prong_length"] and across == pytest.approx(spec["gap"])
    assert scene.fixed_mask.any() and X[scene.fixed_mask, 0].max() < 1e-9  # the base's back face only
    # The resolution knob scales it like the other scenes (5k is 6,048 tets, 35k 32,046).
    assert 3_000 < mesh.tet_count < 7_000
    assert 25_000 < load_scene("fork", resolution="35k").mesh.tet_count < 45_000


def _straddling(hierarchy, scene) -> int:
    """Handles owning nodes of both prongs in their outer halves (towards the tips)."""
    a, b, _ = _parts(scene)
    outer = scene.mesh.vertices[:, 0] > scene.mesh_spec["base_length"] + scene.mesh_spec["prong_length"] / 2
    owner = hierarchy.levels[0].handle_of
    return len(set(owner[a & outer]) & set(owner[b & outer]))


def test_clustering_decides_whether_handles_straddle_the_gap(fork, tmp_path):
    scene, model = fork
    args = (scene.mesh, model.fixed_mask, model.pattern, "50/all")
    geodesic, euclidean = build_hierarchy(*args), build_hierarchy(*args, clustering="euclidean")
    assert geodesic.clustering == "geodesic" and _straddling(geodesic, scene) == 0
    assert _straddling(euclidean, scene) > 0  # measured: 8 of the 50 handles
    # The damage rebuild keeps the clustering, and its split leaves no handle across any gap.
    again = rebuild_for_damage(euclidean, scene.mesh, model.fixed_mask, model.pattern, np.zeros(model.edge_count, bool))
    assert again.clustering == "euclidean" and _straddling(again, scene) == 0
    with pytest.raises(SolverError, match="clustering"):
        build_hierarchy(*args, clustering="manhattan")
    path = tmp_path / "fork.yaml"
    path.write_text(textwrap.dedent("""
        mesh: {type: fork, prong_length: 0.2, thickness: 0.03, gap: 0.006, base_length: 0.03}
        material: {model: neohookean, youngs_modulus: 5.0e4, poisson_ratio: 0.45, density: 1000.0}
        fixed: [{slab: {axis: x, end: min, thickness: 1.0e-6}}]
        solver: {name: multigrid, clustering: manhattan}
        resolution: 200
    """))
    with pytest.raises(SceneError, match=r"solver\.clustering"):
        load_scene(path)


def _push(scene, model, **solver) -> tuple[float, float]:
    """(tip displacement of prong A [m], that of prong B / that of A) after STEPS steps of a push
    on A's tip, with the scene's solver and these overrides."""
    sim = scene.make_solver(model, **solver)
    control = scene.make_control(model)
    tip_a, tip_b = _tip(scene, -1), _tip(scene, +1)
    force = np.zeros((model.node_count, 3))
    force[tip_a, 2] = PUSH_N / tip_a.sum()
    control.external_force.assign(force)
    s0, s1 = State(model), State(model)
    for _ in range(STEPS):
        sim.step(s0, s1, control, scene.dt)
        s0, s1 = s1, s0
    u = s0.positions.numpy() - scene.mesh.vertices
    moved_a = np.linalg.norm(u[tip_a].mean(axis=0))
    return moved_a, np.linalg.norm(u[tip_b].mean(axis=0)) / moved_a


def test_pushing_one_prong_barely_moves_the_other(fork):
    scene, model = fork
    assert scene.solver == {"name": "multigrid", "grid": "50/all", "preset": "paper", "newton_iterations": 1}
    moved_ref, reference = _push(scene, model, name="direct")  # converged Newton, sparse direct solves
    moved_geo, geodesic = _push(scene, model)  # the scene's own interactive setting
    moved_euc, euclidean = _push(scene, model, clustering="euclidean")
    # Physically B follows only through the clamped base's flex: measured 0.54 % of A's motion.
    assert reference < 0.01
    # The bound: twice the physical answer, but at least 2 %. One paper V-cycle per step moves A
    # only about half as far as the converged solve (measured 0.47x) while B's tiny motion
    # through the base is the same, so the multigrid's ratio is about twice the reference on its
    # own (measured 1.15 %); 2 % allows for that, and is still 40x below the Euclidean drag.
    fraction = max(2.0 * reference, 0.02)
    assert min(moved_geo, moved_euc) > 0.2 * moved_ref  # both really pushed A (measured 0.47x, 0.29x)
    assert geodesic < fraction, f"geodesic: B moved {geodesic:.2%} of A (bound {fraction:.2%})"
    # Euclidean handles glue the tips together: B moves almost as far as A (measured 87 %).
    assert euclidean > fraction, f"euclidean: B moved only {euclidean:.2%} of A (bound {fraction:.2%})"
    assert euclidean > 0.5
