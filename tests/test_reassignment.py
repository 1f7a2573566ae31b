"""Handles reassigned after cracks by repairing only what the broken edges reach
(`linalg.reassignment`, issue 17) give the same hierarchy as the full rebuild
(`hierarchy.rebuild_for_damage`), array for array: handles, samples, members, coarse patterns
and gather maps, so the same coarse operators."""

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from benchmarks.reassignment import crack, crack_plane
from gfem_sim import State
from gfem_sim.linalg.hierarchy import (CoarseLevel, build_hierarchy, length_graph, nearest_sample_exact,
                                       rebuild_for_damage)
from gfem_sim.linalg.reassignment import HandleReassignment
from gfem_sim.scene.scene import load_scene

FIELDS = [f for f in CoarseLevel.__dataclass_fields__]


def assert_same_hierarchy(got, want):
    assert got.handle_counts == want.handle_counts
    for k, (a, b) in enumerate(zip(got.levels, want.levels)):
        for f in FIELDS:
            assert np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))), f"level {k}: {f} differs"


@pytest.fixture(scope="module")
def models():
    """Charpy (the fracture scene, one coarse level) and the block with two coarse levels."""
    out = {}
    for name, grid in (("charpy", "50/all"), ("block", "20/200/all")):
        scene = load_scene(name)
        model = scene.build_model("cpu")
        out[name] = (model, build_hierarchy(model.mesh, model.fixed_mask, model.pattern, grid))
    return out


def test_the_exact_nearest_sample_is_the_nearest_with_ties_to_the_lowest(models):
    model, hierarchy = models["block"]
    graph = length_graph(model.mesh)
    samples = hierarchy.levels[0].sample_nodes
    d = dijkstra(graph, directed=False, indices=samples)  # (samples, nodes), every distance
    want = np.argmin(d, axis=0)  # the first of equal minima: the lowest sample
    ties = np.sum(d == d.min(axis=0), axis=0) > 1
    assert ties.sum() > 10, "a lattice mesh has equidistant nodes: the tie rule is exercised"
    assert np.array_equal(nearest_sample_exact(graph, samples), want)


@pytest.mark.parametrize("name", ["charpy", "block"])
def test_a_growing_crack_and_scattered_breaks_give_the_full_rebuilds_hierarchy(models, name, rng):
    model, hierarchy = models[name]
    mesh = model.mesh
    inc = HandleReassignment(hierarchy, mesh, model.fixed_mask, model.pattern)
    damaged = np.zeros(mesh.edges.shape[0], bool)
    for k, fraction in enumerate((0.15, 0.3, 0.5, 0.75, 1.01)):
        damaged |= crack(mesh, fraction)
        if k % 2:
            damaged |= rng.random(damaged.size) < 0.003  # breaks all over: many handles touched
        assert_same_hierarchy(inc.update(damaged), rebuild_for_damage(hierarchy, mesh, model.fixed_mask, model.pattern, damaged))
        if k == 2:  # a crack-only increment recomputes a small part of the mesh
            assert 0 < inc.last_recomputed < 0.2 * mesh.node_count, inc.last_recomputed
    # Cut through: no handle has members on both sides (the coarse space does not glue it).
    level = inc.hierarchy.levels[0]
    X = mesh.vertices
    side = X[:, 0] > crack_plane(mesh)

    def one_side_each(handle_of):
        owned = handle_of >= 0
        return np.all(np.bincount(handle_of[owned], weights=side[owned]) % np.bincount(handle_of[owned]) == 0)

    assert one_side_each(level.handle_of) and not one_side_each(hierarchy.levels[0].handle_of)


def test_a_fragment_with_no_sample_and_a_node_with_no_edge_left(models):
    """A corner cut off (a fragment no kept sample reaches: it gets handles of its own) and one
    node whose every edge broke (it belongs to no handle)."""
    model, hierarchy = models["charpy"]
    mesh = model.mesh
    X, e = mesh.vertices, mesh.edges
    samples = set(hierarchy.levels[0].sample_nodes.tolist())
    lo, hi = X.min(axis=0), X.max(axis=0)
    corners = [np.all(np.where(np.array(side), X >= hi - 0.15 * (hi - lo), X <= lo + 0.15 * (hi - lo)), axis=1)
               for side in np.ndindex(2, 2, 2)]
    # Samples are furthest points: corners hold them. A corner region that holds none:
    corner = next(c for c in corners if np.count_nonzero(c) > 3 and not samples & set(np.flatnonzero(c).tolist())
                  and not model.fixed_mask[c].any())
    inside = np.flatnonzero(corner)
    cut = corner[e[:, 0]] != corner[e[:, 1]]
    lonely = next(v for v in range(mesh.node_count) if not corner[v] and not model.fixed_mask[v] and v not in samples)
    isolated = (e[:, 0] == lonely) | (e[:, 1] == lonely)
    inc = HandleReassignment(hierarchy, mesh, model.fixed_mask, model.pattern)
    for damaged in (cut, cut | isolated):
        got = inc.update(damaged)
        assert_same_hierarchy(got, rebuild_for_damage(hierarchy, mesh, model.fixed_mask, model.pattern, damaged))
    level = got.levels[0]
    assert level.handle_of[lonely] == -1
    owned = np.unique(level.handle_of[inside])
    assert owned.size >= 1 and np.all(owned >= 0) and not np.isin(level.sample_nodes[owned], list(samples)).any()


def test_healed_edges_start_over():
    """A reset clears the damage: the reassignment then starts again from the intact mesh."""
    scene = load_scene("charpy")
    model = scene.build_model("cpu")
    hierarchy = build_hierarchy(model.mesh, model.fixed_mask, model.pattern, "50/all")
    inc = HandleReassignment(hierarchy, model.mesh, model.fixed_mask, model.pattern)
    inc.update(crack(model.mesh, 0.6))
    less = crack(model.mesh, 0.3)
    assert_same_hierarchy(inc.update(less), rebuild_for_damage(hierarchy, model.mesh, model.fixed_mask, model.pattern, less))


def test_the_multigrid_solver_reassigns_incrementally_after_a_cut():
    """The solver's crack path (notify_damage) uses the incremental reassignment: its hierarchy
    after two cuts is the full rebuild's, and after a reset the one it was built with."""
    scene = load_scene("block")
    model = scene.build_model("cpu")
    solver = scene.make_solver(model)
    assert solver._reassignment is not None
    state = State(model)
    for fraction in (0.4, 0.8):
        damaged = crack(model.mesh, fraction)
        state.damage.assign(damaged.astype(np.int32))
        state.damage_version += 1
        solver.notify_damage(state)
        assert_same_hierarchy(solver.hierarchy, rebuild_for_damage(solver.base_hierarchy, model.mesh, model.fixed_mask,
                                                                   model.pattern, damaged))
    assert solver.handle_rebuilds == 2
    state.damage.zero_()
    state.damage_version += 1
    solver.notify_damage(state)
    assert solver.hierarchy is solver.base_hierarchy
