"""Tests of gfem_sim.visual: the watertight render surface split along damaged edges."""

import time

import meshio
import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial
from scipy.spatial.transform import Rotation
import trimesh

from gfem_sim import export as gfem_export, visual as gv
from gfem_sim.errors import MeshError
import gfem_sim.mesh as gm

PLANE_X = 0.47  # on no lattice plane of the meshes below


# ------------------------------------------------------------------------------ helpers


def edge_counts(triangles: np.ndarray, piece: np.ndarray | None = None):
    """(uses of each undirected edge, uses of each directed edge, whether the two triangles at
    each undirected edge used twice are of the same piece) of a triangle list."""
    directed = triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    span = int(triangles.max()) + 1
    ordered = np.sort(directed, axis=1)
    keys, inverse, undirected = np.unique(ordered[:, 0] * span + ordered[:, 1], return_inverse=True,
                                          return_counts=True)
    same_piece = np.ones(len(keys), dtype=bool)
    if piece is not None:
        edge_piece = np.repeat(piece, 3)
        low = np.full(len(keys), np.iinfo(np.int64).max)
        high = np.full(len(keys), -1)
        np.minimum.at(low, inverse.ravel(), edge_piece)
        np.maximum.at(high, inverse.ravel(), edge_piece)
        same_piece = low == high
    return undirected, np.unique(directed[:, 0] * span + directed[:, 1], return_counts=True)[1], same_piece


def link_components(triangles: np.ndarray, vertex_count: int) -> np.ndarray:
    """(V,) number of connected components of each vertex's link (1 where the surface is a disk
    around the vertex, 2+ where sheets pinch together at it)."""
    a, b, c = triangles.T.astype(np.int64)
    centre = np.concatenate([a, b, c])
    left = centre * vertex_count + np.concatenate([b, c, a])
    right = centre * vertex_count + np.concatenate([c, a, b])
    keys, inverse = np.unique(np.concatenate([left, right]), return_inverse=True)
    k = len(left)
    graph = scipy.sparse.coo_matrix((np.ones(k), (inverse[:k], inverse[k:])), shape=(len(keys),) * 2)
    count, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    owner = keys // vertex_count
    pairs = np.unique(owner * count + label)
    return np.bincount(pairs // count, minlength=vertex_count)


def intact_components(mesh: gm.TetMesh, damaged: np.ndarray) -> int:
    a, b = mesh.edges[~damaged].T
    graph = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(mesh.node_count,) * 2)
    return scipy.sparse.csgraph.connected_components(graph, directed=False)[0]


def triangle_volumes(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T,) signed volume [m^3] of the tetrahedron (origin, triangle) of each triangle."""
    v = vertices[triangles]
    return np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])) / 6.0


def assert_closed(surface: gv.VisualSurface, positions: np.ndarray, volume: float | None = None):
    """Watertight, consistently wound, vertex-manifold surface whose pieces are closed on their
    own; with `volume`, the pieces' volumes are positive and add up to it (1e-9 relative).
    Returns the piece volumes."""
    undirected, directed, same_piece = edge_counts(surface.triangles, surface.triangle_piece)
    assert (undirected == 2).all(), f"edge use counts {np.unique(undirected)}"
    assert (directed == 1).all(), "some edge is used twice in the same direction"
    assert same_piece.all(), "an edge joins triangles of two pieces"
    assert (link_components(surface.triangles, surface.vertex_count) == 1).all(), "pinched vertex"
    assert len(np.unique(surface.triangles)) == surface.vertex_count  # no unused vertex
    whole = surface.to_trimesh(positions)
    assert whole.is_watertight and whole.is_winding_consistent
    vertices = surface.vertices(positions)
    piece_volumes = np.bincount(surface.triangle_piece, triangle_volumes(vertices, surface.triangles),
                                minlength=surface.piece_count)
    assert np.bincount(surface.triangle_piece).min() > 0
    if surface.piece_count <= 8:  # trimesh per piece is slow for hundreds of fragments
        pieces = surface.pieces(positions)
        assert len(pieces) == surface.piece_count
        for piece, piece_volume in zip(pieces, piece_volumes):
            assert piece.is_watertight and piece.is_winding_consistent
            assert piece.volume == pytest.approx(piece_volume, rel=1e-9, abs=1e-15)
    if volume is not None:
        assert whole.volume == pytest.approx(volume, rel=1e-9)
        assert piece_volumes.sum() == pytest.approx(volume, rel=1e-9)
        assert piece_volumes.min() > 0
    return piece_volumes


def plane_cut(mesh: gm.TetMesh, x0: float, where=None) -> tuple[np.ndarray, np.ndarray]:
    """(damaged, cut_parameter) for every edge crossing the plane x = x0 (and `where`)."""
    a, b = mesh.edges.T
    xa, xb = mesh.vertices[a, 0], mesh.vertices[b, 0]
    assert not np.any(mesh.vertices[:, 0] == x0)
    damaged = (xa - x0) * (xb - x0) < 0
    if where is not None:
        damaged &= where
    tau = np.full(len(a), np.nan)
    tau[damaged] = (x0 - xa[damaged]) / (xb[damaged] - xa[damaged])
    return damaged, tau


def clipped_volume(mesh: gm.TetMesh, x0: float) -> float:
    """Volume [m^3] of the part of the tet mesh with x < x0 (exact up to rounding)."""
    x = mesh.vertices[mesh.tets]  # (m, 4, 3)
    below = x[:, :, 0] < x0
    total = mesh.volumes[below.all(axis=1)].sum()
    for t in np.flatnonzero(below.any(axis=1) & ~below.all(axis=1)):
        points = [x[t, i] for i in range(4) if below[t, i]]
        for i, j in gm.TET_EDGE_PAIRS:
            if below[t, i] != below[t, j]:
                s = (x0 - x[t, i, 0]) / (x[t, j, 0] - x[t, i, 0])
                points.append((1 - s) * x[t, i] + s * x[t, j])
        total += scipy.spatial.ConvexHull(np.array(points)).volume
    return float(total)


def rigid(positions: np.ndarray, rotation: np.ndarray, translation, about) -> np.ndarray:
    return (positions - about) @ rotation.T + about + np.asarray(translation)


@pytest.fixture(scope="module")
def cube() -> gm.TetMesh:
    return gm.box((1.0, 1.0, 1.0), (6, 6, 6))


@pytest.fixture(scope="module")
def ball() -> gm.TetMesh:
    return gm.sphere(1.0, 8)


# ------------------------------------------------------------------------------ no damage


@pytest.mark.parametrize("name", ["cube", "ball"])
def test_no_damage_is_the_boundary(name, request):
    mesh = request.getfixturevalue(name)
    surface = gv.build_visual_surface(mesh, np.zeros(len(mesh.edges), dtype=bool))
    assert surface.triangles.dtype == np.int32 and surface.triangle_piece.dtype == np.int32
    assert isinstance(surface.embedding, scipy.sparse.csr_matrix)
    assert surface.embedding.shape == (len(mesh.boundary_nodes), mesh.node_count)
    assert len(surface.triangles) == len(mesh.boundary_faces)
    assert surface.piece_count == 1 and not surface.triangle_is_crack.any()
    assert_closed(surface, mesh.vertices, volume=mesh.volumes.sum())
    ours, theirs = surface.to_trimesh(mesh.vertices), mesh.surface_trimesh()
    assert ours.area == pytest.approx(theirs.area, rel=1e-12)
    assert ours.volume == pytest.approx(theirs.volume, rel=1e-12)
    # Same triangles, once vertex ids are mapped back to nodes.
    node_of_vertex = surface.embedding.indices[surface.embedding.indptr[:-1]]
    assert np.array_equal(
        np.unique(np.sort(node_of_vertex[surface.triangles], axis=1), axis=0),
        np.unique(np.sort(mesh.boundary_faces, axis=1), axis=0),
    )
    assert gv.build_visual_surface(mesh).triangles.shape == surface.triangles.shape  # None = intact


# ------------------------------------------------------------------------------ planar cuts


@pytest.mark.parametrize("name", ["cube", "ball"])
def test_full_planar_cut_gives_two_exact_pieces(name, request):
    mesh = request.getfixturevalue(name)
    damaged, tau = plane_cut(mesh, PLANE_X)
    surface = gv.build_visual_surface(mesh, damaged, tau)
    assert surface.piece_count == 2
    assert_closed(surface, mesh.vertices, volume=mesh.volumes.sum())
    pieces = surface.pieces(mesh.vertices)
    vertices = surface.vertices(mesh.vertices)
    crack = np.unique(surface.triangles[surface.triangle_is_crack])
    assert crack.size and np.abs(vertices[crack, 0] - PLANE_X).max() < 1e-12
    below = clipped_volume(mesh, PLANE_X)
    expected = {1.0 * PLANE_X, 1.0 - PLANE_X} if name == "cube" else {below, mesh.volumes.sum() - below}
    volumes = sorted(p.volume for p in pieces)
    np.testing.assert_allclose(volumes, sorted(expected), rtol=1e-9)
    if name == "cube":
        np.testing.assert_allclose(volumes, [PLANE_X, 1 - PLANE_X], rtol=1e-12)
    # Each piece sits on its side of the plane.
    for piece in pieces:
        x = piece.vertices[:, 0]
        assert (x <= PLANE_X + 1e-12).all() or (x >= PLANE_X - 1e-12).all()


@pytest.mark.parametrize("motion", ["translation", "rigid"])
def test_crack_opens_when_one_piece_moves(cube, motion):
    damaged, tau = plane_cut(cube, PLANE_X)
    surface = gv.build_visual_surface(cube, damaged, tau)
    right = cube.vertices[:, 0] > PLANE_X
    moved = cube.vertices.copy()
    if motion == "translation":
        moved[right] += [0.2, 0.0, 0.0]
    else:
        rotation = Rotation.from_rotvec(np.radians(5.0) * np.array([0.3, 0.2, 1.0]) / np.sqrt(1.13)).as_matrix()
        moved[right] = rigid(cube.vertices[right], rotation, [0.3, 0.05, -0.02], cube.vertices[right].mean(axis=0))
    assert_closed(surface, moved)
    pieces = surface.pieces(moved)
    sides = [p.vertices[:, 0].mean() > PLANE_X for p in pieces]
    left_piece, right_piece = pieces[sides.index(False)], pieces[sides.index(True)]
    # Disjoint: a plane separates them, with a gap.
    gap = right_piece.vertices[:, 0].min() - left_piece.vertices[:, 0].max()
    assert gap > 0.05
    distance = trimesh.proximity.closest_point(left_piece, right_piece.vertices)[1]
    assert distance.min() > 0.05
    # Every vertex of the moved piece followed its piece's rigid motion exactly.
    at_rest = surface.vertices(cube.vertices)
    now = surface.vertices(moved)
    on_right = np.unique(surface.triangles[surface.triangle_piece == sides.index(True)])
    if motion == "translation":
        np.testing.assert_allclose(now[on_right], at_rest[on_right] + [0.2, 0, 0], rtol=0, atol=1e-12)
    else:
        expected = rigid(at_rest[on_right], rotation, [0.3, 0.05, -0.02], cube.vertices[right].mean(axis=0))
        np.testing.assert_allclose(now[on_right], expected, rtol=0, atol=1e-12)
    on_left = np.unique(surface.triangles[surface.triangle_piece == sides.index(False)])
    np.testing.assert_array_equal(now[on_left], at_rest[on_left])


def test_partial_cut_keeps_one_piece(cube):
    a, b = cube.edges.T
    lower_half = (cube.vertices[a, 1] < 0.5) & (cube.vertices[b, 1] < 0.5)
    damaged, tau = plane_cut(cube, PLANE_X, where=lower_half)
    surface = gv.build_visual_surface(cube, damaged, tau)
    assert surface.piece_count == 1 and surface.triangle_is_crack.any()
    assert_closed(surface, cube.vertices, volume=1.0)
    crack = np.unique(surface.triangles[surface.triangle_is_crack])
    assert np.abs(surface.vertices(cube.vertices)[crack, 0] - PLANE_X).max() < 1e-12
    # Pulling the lower half apart opens the slit; it stays closed and gains volume.
    pulled = cube.vertices.copy()
    lower = cube.vertices[:, 1] < 0.5
    pulled[lower & (cube.vertices[:, 0] > PLANE_X), 0] += 0.01
    pulled[lower & (cube.vertices[:, 0] < PLANE_X), 0] -= 0.01
    assert_closed(surface, pulled)


# ------------------------------------------------------------------------------ random damage


@pytest.mark.parametrize(
    "make",
    [lambda: gm.box((1, 1, 1), (3, 3, 3)), lambda: gm.sphere(1.0, 5), lambda: gm.beam(1.0, 0.2, 0.2, (5, 1, 1))],
    ids=["box3", "sphere5", "beam5x1x1"],
)
def test_random_damage_stays_watertight(make):
    mesh = make()
    rng = np.random.default_rng(2024)
    total = mesh.volumes.sum()
    edge_count = len(mesh.edges)
    for trial in range(120):
        density = (0.02, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)[trial % 7]
        if trial % 3 == 2:  # damage around random nodes (fragments, isolated cells)
            nodes = rng.choice(mesh.node_count, max(1, int(density * 0.3 * mesh.node_count)), replace=False)
            damaged = np.isin(mesh.edges, nodes).any(axis=1)
        else:
            damaged = rng.random(edge_count) < density
        cut = np.where(rng.random(edge_count) < 0.5, rng.uniform(0.02, 0.98, edge_count), np.nan)
        surface = gv.build_visual_surface(mesh, damaged, cut if trial % 2 else None)
        assert surface.piece_count == intact_components(mesh, damaged)
        assert_closed(surface, mesh.vertices, volume=total)  # includes: every piece volume > 0
        # Deformed: topology unchanged, so still closed; crack sides may now separate.
        jiggle = mesh.vertices + rng.normal(scale=0.01, size=mesh.vertices.shape)
        assert surface.to_trimesh(jiggle).is_watertight


def test_every_tet_damage_pattern_closes():
    """All 64 damage patterns of a lone tet (each of its 6 edges on the boundary) and of the
    central tet of a cube (edges shared with the neighbours, so cracks end inside)."""
    lone = gm.validate(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]), np.array([[0, 1, 2, 3]]))
    cube = gm.box((1, 1, 1), (2, 2, 2))
    centre = int(np.argmin(np.linalg.norm(cube.vertices[cube.tets].mean(axis=1) - 0.5, axis=1)))
    for mesh, tet in ((lone, 0), (cube, centre)):
        for pattern in range(64):
            damaged = np.zeros(len(mesh.edges), dtype=bool)
            damaged[mesh.tet_edges[tet][(pattern >> np.arange(6)) & 1 == 1]] = True
            surface = gv.build_visual_surface(mesh, damaged)
            assert surface.piece_count == intact_components(mesh, damaged)
            assert_closed(surface, mesh.vertices, volume=mesh.volumes.sum())


def test_two_opposite_slits_do_not_pinch():
    """A tet with only two opposite edges damaged holds two slits whose fronts both pass through
    its centroid; each slit gets its own centroid copy, so no vertex is non-manifold."""
    mesh = gm.box((1, 1, 1), (2, 2, 2))
    tet = 0
    local = [0, 5]  # edges (0, 1) and (2, 3)
    damaged = np.zeros(len(mesh.edges), dtype=bool)
    damaged[mesh.tet_edges[tet, local]] = True
    surface = gv.build_visual_surface(mesh, damaged)
    assert_closed(surface, mesh.vertices, volume=1.0)
    centre = mesh.vertices[mesh.tets[tet]].mean(axis=0)
    at_centre = np.linalg.norm(surface.vertices(mesh.vertices) - centre, axis=1) < 1e-12
    assert at_centre.sum() == 2


def test_isolated_node_is_its_own_closed_cell(cube):
    interior = int(np.argmin(np.linalg.norm(cube.vertices - [0.5, 0.5, 0.5], axis=1)))
    corner = int(np.argmin(np.linalg.norm(cube.vertices - [1.0, 0.0, 1.0], axis=1)))
    for node in (interior, corner):
        damaged = (cube.edges == node).any(axis=1)
        surface = gv.build_visual_surface(cube, damaged)
        assert surface.piece_count == 2
        assert_closed(surface, cube.vertices, volume=1.0)
        pieces = surface.pieces(cube.vertices)
        # With midpoint cuts the cell is the union of the corner tets (x_i, 3 edge midpoints),
        # an eighth of each tet at the node.
        cell = cube.volumes[(cube.tets == node).any(axis=1)].sum() / 8.0
        small = min(pieces, key=lambda p: p.volume)
        assert small.volume == pytest.approx(cell, rel=1e-12)
        assert np.linalg.norm(small.vertices - cube.vertices[node], axis=1).max() <= 0.5 * np.sqrt(3) / 6 + 1e-12
        # No tet around the node moves with it alone: it has no anchor and only translates.
        moved = cube.vertices.copy()
        moved[node] += [0.05, -0.02, 0.01]
        before = surface.vertices(cube.vertices)
        after = surface.vertices(moved)
        shifted = np.linalg.norm(after - before, axis=1) > 0
        np.testing.assert_allclose(after[shifted] - before[shifted], np.tile([0.05, -0.02, 0.01], (shifted.sum(), 1)),
                                   rtol=0, atol=1e-12)
        assert shifted.sum() == len(small.vertices)


# ------------------------------------------------------------------------------ embedding


def _damage_cases(mesh, rng):
    full = plane_cut(mesh, PLANE_X)
    a, b = mesh.edges.T
    partial = plane_cut(mesh, PLANE_X, where=(mesh.vertices[a, 1] < 0.5) & (mesh.vertices[b, 1] < 0.5))
    sparse = (rng.random(len(mesh.edges)) < 0.15, None)
    return {"full": full, "partial": partial, "random": sparse}


@pytest.mark.parametrize("mesh_name", ["cube", "ball"])
def test_embedding_is_linear_and_affine_exact(mesh_name, request):
    """On the ball some crack-side nodes lie in no tet that their side holds whole, and borrow
    the anchor of a neighbour: still affine-exact."""
    cube = request.getfixturevalue(mesh_name)
    rng = np.random.default_rng(7)
    for name, (damaged, tau) in _damage_cases(cube, rng).items():
        surface = gv.build_visual_surface(cube, damaged, tau)
        positions = cube.vertices + rng.normal(scale=0.02, size=cube.vertices.shape)
        np.testing.assert_array_equal(surface.vertices(positions), surface.embedding @ positions + surface.offset)
        anchored = ~surface.offset.any(axis=1)
        if name != "random":
            assert anchored.all(), name  # every crack side of a plane cut has an anchor tet
        at_rest = surface.vertices(cube.vertices)
        rotation = Rotation.random(random_state=3).as_matrix()
        general = rng.normal(size=(3, 3)) + 2 * np.eye(3)
        for matrix in (rotation, general):
            shift = rng.normal(size=3)
            moved = surface.vertices(cube.vertices @ matrix.T + shift)
            np.testing.assert_allclose(moved[anchored], at_rest[anchored] @ matrix.T + shift, rtol=0, atol=1e-12)
        # Rows of anchorless copies are their group's node centroid: translations stay exact.
        shift = np.array([0.3, -0.1, 0.2])
        np.testing.assert_allclose(surface.vertices(cube.vertices + shift), at_rest + shift, rtol=0, atol=1e-12)
        # Row sums are 1 (affine combinations).
        np.testing.assert_allclose(np.asarray(surface.embedding.sum(axis=1)).ravel(), 1.0, rtol=0, atol=1e-12)


def test_whole_group_copies_are_convex_combinations(cube):
    damaged, tau = plane_cut(cube, PLANE_X)
    surface = gv.build_visual_surface(cube, damaged, tau)
    row_min = np.minimum.reduceat(surface.embedding.data, surface.embedding.indptr[:-1])
    # Boundary vertices and all copies away from the crack are convex; extrapolated rows
    # (crack sides) may hold negative weights, but only on crack vertices.
    negative = np.flatnonzero(row_min < 0)
    crack_vertices = np.unique(surface.triangles[surface.triangle_is_crack])
    assert np.isin(negative, crack_vertices).all()


def test_cut_parameter_endpoints_and_int_damage(cube):
    damaged, tau = plane_cut(cube, PLANE_X)
    tau[damaged] = np.where(np.arange(damaged.sum()) % 2, 0.0, 1.0)
    surface = gv.build_visual_surface(cube, damaged.astype(np.int32), tau)
    assert surface.piece_count == 2
    assert_closed(surface, cube.vertices, volume=1.0)


# ------------------------------------------------------------------------------ validation


def test_inputs_are_checked(cube):
    edge_count = len(cube.edges)
    ok = np.zeros(edge_count, dtype=bool)
    with pytest.raises(MeshError, match="damaged must have shape"):
        gv.build_visual_surface(cube, ok[:-1])
    with pytest.raises(MeshError, match="damaged must be a bool"):
        gv.build_visual_surface(cube, ok.astype(float))
    with pytest.raises(MeshError, match=r"damaged\[3\]"):
        gv.build_visual_surface(cube, np.where(np.arange(edge_count) == 3, 2, 0))
    with pytest.raises(MeshError, match="mesh must be"):
        gv.build_visual_surface(cube.vertices, ok)
    damaged = ok.copy()
    damaged[5] = True
    with pytest.raises(MeshError, match=r"cut_parameter\[5\]"):
        gv.build_visual_surface(cube, damaged, np.where(damaged, 1.5, np.nan))
    with pytest.raises(MeshError, match=r"cut_parameter\[5\]"):
        gv.build_visual_surface(cube, damaged, np.where(damaged, np.inf, np.nan))
    with pytest.raises(MeshError, match="cut_parameter must have shape"):
        gv.build_visual_surface(cube, damaged, np.zeros(3))
    with pytest.raises(MeshError, match="cut_parameter must be a float"):
        gv.build_visual_surface(cube, damaged, np.zeros(edge_count, dtype=int))
    # Values where not damaged are not read.
    gv.build_visual_surface(cube, damaged, np.where(damaged, 0.3, 7.0))
    surface = gv.build_visual_surface(cube, damaged)
    bad = cube.vertices.copy()
    bad[4, 1] = np.nan
    with pytest.raises(MeshError, match=r"positions\[4\] is not finite"):
        surface.vertices(bad)
    with pytest.raises(MeshError, match="positions must have shape"):
        surface.vertices(cube.vertices[:-1])
    with pytest.raises(MeshError, match="positions must be a real numeric"):
        surface.vertices(np.zeros((cube.node_count, 3), dtype=complex))


# ------------------------------------------------------------------------------ files


def test_export_round_trip(cube, tmp_path):
    damaged, tau = plane_cut(cube, PLANE_X)
    surface = gv.build_visual_surface(cube, damaged, tau)
    moved = cube.vertices.copy()
    moved[cube.vertices[:, 0] > PLANE_X] += [0.1, 0.0, 0.0]
    expected = surface.vertices(moved)
    for suffix in (".obj", ".ply"):
        path = tmp_path / f"surface{suffix}"
        gfem_export.export_surface(path, surface, moved)
        loaded = trimesh.load(path, process=False, force="mesh")
        assert len(loaded.vertices) == surface.vertex_count
        assert len(loaded.faces) == len(surface.triangles)
        np.testing.assert_allclose(np.asarray(loaded.vertices), expected, atol=1e-6)
    gfem_export.export_surface(tmp_path / "surface.stl", surface, moved)
    assert len(trimesh.load(tmp_path / "surface.stl", force="mesh").faces) == len(surface.triangles)
    with pytest.raises(MeshError, match="surface format"):
        gfem_export.export_surface(tmp_path / "surface.xyz", surface, moved)

    gfem_export.export_tet_mesh(tmp_path / "body.vtu", cube, moved, damaged)
    loaded = meshio.read(tmp_path / "body.vtu")
    np.testing.assert_allclose(loaded.points, moved, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(loaded.cells_dict["tetra"], cube.tets)
    counts = loaded.cell_data["damaged_edges"][0]
    np.testing.assert_array_equal(counts, damaged[cube.tet_edges].sum(axis=1))
    np.testing.assert_allclose(loaded.point_data["displacement"], moved - cube.vertices, atol=1e-12)
    gfem_export.export_tet_mesh(tmp_path / "intact.vtu", cube, cube.vertices)
    assert (meshio.read(tmp_path / "intact.vtu").cell_data["damaged_edges"][0] == 0).all()
    with pytest.raises(MeshError, match="positions"):
        gfem_export.export_tet_mesh(tmp_path / "bad.vtu", cube, moved[:-1])


# ------------------------------------------------------------------------------ speed


def test_build_speed_35k_sphere():
    """Prints build times for the 35k-tet sphere (target < 0.5 s each); asserts only closure."""
    mesh = gm.sphere(0.1, 22)
    _ = mesh.edges, mesh.boundary_faces  # the simulator has these cached already
    edge_count = len(mesh.edges)
    rng = np.random.default_rng(0)
    random = np.zeros(edge_count, dtype=bool)
    random[rng.choice(edge_count, 1000, replace=False)] = True
    plane = plane_cut(mesh, 0.0123)
    cases = {"no damage": (None, None), "1000 random edges": (random, None),
             f"plane cut ({int(plane[0].sum())} edges)": plane}
    for name, (damaged, tau) in cases.items():
        times = []
        for _ in range(3):
            start = time.perf_counter()
            surface = gv.build_visual_surface(mesh, damaged, tau)
            times.append(time.perf_counter() - start)
        start = time.perf_counter()
        surface.vertices(mesh.vertices)
        frame = time.perf_counter() - start
        print(f"\nvisual surface, {mesh.tet_count} tets, {name}: build {min(times) * 1e3:.1f} ms, "
              f"{len(surface.triangles)} triangles, {surface.vertex_count} vertices, "
              f"frame {frame * 1e3:.2f} ms")
        assert surface.to_trimesh(mesh.vertices).is_watertight
