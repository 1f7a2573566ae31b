"""Tests of gfem_sim.mesh: lattice generators, derived tables, validation, file I/O, surfaces."""

import logging

import meshio
import numpy as np
import pytest
import scipy.spatial
import trimesh

from gfem_sim.errors import MeshError
import gfem_sim.mesh as gm
from gfem_sim.mesh import lattice

UNIT_TET = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def face_counts(mesh: gm.TetMesh) -> np.ndarray:
    """How many tets share each distinct face."""
    faces = np.sort(mesh.tets[:, gm.TET_FACES].reshape(-1, 3), axis=1)
    return np.unique(faces, axis=0, return_counts=True)[1]


def same_mesh(a: gm.TetMesh, b: gm.TetMesh) -> bool:
    """Same vertex positions and tets, up to vertex numbering and tet orientation/order."""
    if a.node_count != b.node_count or a.tet_count != b.tet_count:
        return False
    distance, b_of_a = scipy.spatial.cKDTree(b.vertices).query(a.vertices)
    if distance.max() > 1e-12 or len(np.unique(b_of_a)) != a.node_count:
        return False
    tets_a = np.sort(b_of_a[a.tets], axis=1)
    tets_b = np.sort(b.tets, axis=1)
    return np.array_equal(np.unique(tets_a, axis=0), np.unique(tets_b, axis=0))


# ------------------------------------------------------------------------------ box and beam


@pytest.fixture(scope="module")
def brick() -> gm.TetMesh:
    return gm.box(size=(0.3, 0.2, 0.1), cells=(6, 4, 3), origin=(1.0, -2.0, 0.5))


def test_box_counts_and_dtypes(brick):
    assert brick.tet_count == 6 * 6 * 4 * 3
    assert brick.node_count == 7 * 5 * 4
    assert brick.vertices.dtype == np.float64 and brick.vertices.flags.c_contiguous
    assert brick.tets.dtype == np.int32 and brick.tets.flags.c_contiguous
    assert not brick.vertices.flags.writeable and not brick.tets.flags.writeable
    np.testing.assert_allclose(brick.bounds, [[1.0, -2.0, 0.5], [1.3, -1.8, 0.6]], rtol=0, atol=1e-15)


def test_box_volume_positive_and_exact(brick):
    assert (brick.volumes > 0).all()
    assert brick.volumes.sum() == pytest.approx(0.3 * 0.2 * 0.1, rel=1e-12)
    # Every Kuhn tet of a cell is one sixth of it.
    np.testing.assert_allclose(brick.volumes, 0.05 * 0.05 * (0.1 / 3) / 6, rtol=1e-9)


def test_box_is_conforming(brick):
    counts = face_counts(brick)
    assert set(np.unique(counts)) <= {1, 2}
    # The faces used once are exactly the two triangles per square of the outer surface.
    assert (counts == 1).sum() == 2 * 2 * (6 * 4 + 6 * 3 + 4 * 3)
    assert len(brick.boundary_faces) == (counts == 1).sum()


def test_box_boundary_surface(brick):
    surface = brick.surface_trimesh()
    assert surface.is_watertight and surface.is_winding_consistent
    assert surface.euler_number == 2
    assert surface.area == pytest.approx(2 * (0.3 * 0.2 + 0.3 * 0.1 + 0.2 * 0.1), rel=1e-12)
    # Outward orientation: the enclosed volume comes out positive and equal to the box.
    assert surface.volume == pytest.approx(0.3 * 0.2 * 0.1, rel=1e-12)


def test_boundary_faces_point_out_of_their_tet(brick):
    oriented = brick.tets[:, gm.TET_FACES]  # (m, 4, 3)
    corners = brick.vertices[oriented]
    normal = np.cross(corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 0, :])
    outward = corners.mean(axis=2) - brick.vertices[brick.tets].mean(axis=1)[:, None, :]
    assert (np.einsum("tfi,tfi->tf", normal, outward) > 0).all()
    # Boundary faces keep the outward vertex order of their tet.
    rows = {tuple(f) for f in oriented.reshape(-1, 3).tolist()}
    assert all(tuple(f) in rows for f in brick.boundary_faces.tolist())


def test_boundary_nodes(brick):
    nodes = brick.boundary_nodes
    assert nodes.dtype == np.int32
    assert np.array_equal(nodes, np.unique(brick.boundary_faces))
    lo, hi = brick.bounds
    on_side = (np.isclose(brick.vertices, lo) | np.isclose(brick.vertices, hi)).any(axis=1)
    assert np.array_equal(nodes, np.flatnonzero(on_side))


def test_edges_and_tet_edges_agree():
    mesh = gm.box(cells=(3, 4, 5))
    edges = mesh.edges
    assert edges.dtype == np.int32 and mesh.tet_edges.dtype == np.int32
    assert (edges[:, 0] < edges[:, 1]).all()
    assert np.array_equal(edges, np.unique(edges, axis=0))  # unique and lexicographically sorted
    for t in np.random.default_rng(0).choice(mesh.tet_count, 50, replace=False):
        for k, (a, b) in enumerate(gm.TET_EDGE_PAIRS):
            assert edges[mesh.tet_edges[t, k]].tolist() == sorted(mesh.tets[t, [a, b]].tolist())
    # Every edge is used by some tet.
    assert len(np.unique(mesh.tet_edges)) == len(edges)


def test_node_adjacency_holds_rest_lengths():
    mesh = gm.box(size=(2.0, 1.0, 1.0), cells=(2, 1, 1))
    adjacency = mesh.node_adjacency
    assert adjacency.shape == (mesh.node_count, mesh.node_count)
    assert (adjacency != adjacency.T).nnz == 0
    a, b = mesh.edges.T
    lengths = np.linalg.norm(mesh.vertices[a] - mesh.vertices[b], axis=1)
    np.testing.assert_allclose(np.asarray(adjacency[a, b]).ravel(), lengths)
    assert adjacency.nnz == 2 * len(mesh.edges)
    # Kuhn cubes have axis edges (1), face diagonals (sqrt 2) and one body diagonal (sqrt 3).
    np.testing.assert_allclose(np.unique(np.round(lengths, 12)), [1, np.sqrt(2), np.sqrt(3)])


def test_beam_placement():
    mesh = gm.beam(0.5, 0.1, 0.04, cells=(10, 4, 2))
    np.testing.assert_allclose(mesh.bounds, [[0, -0.05, -0.02], [0.5, 0.05, 0.02]], atol=1e-15)
    assert mesh.tet_count == 6 * 10 * 4 * 2
    auto = gm.beam(1.0, 0.1, 0.1)
    assert auto.tet_count == 6 * 40 * 4 * 4
    moved = gm.beam(1.0, 0.2, 0.2, cells=(5, 1, 1), origin=(0, 0, 1))
    np.testing.assert_allclose(moved.bounds, [[0, -0.1, 0.9], [1, 0.1, 1.1]], atol=1e-15)


@pytest.mark.parametrize("cells", [(6, 4, 3), (1, 1, 1), (2, 3, 1)])
def test_five_tet_split_is_a_conforming_tiling(cells):
    """Five tets per cell, mirrored from cell to cell: every cell is tiled exactly (volumes add up,
    all positive), every interior face is shared by two tets, and the outer surface is the same
    two triangles per square as the Kuhn split's."""
    mesh = gm.box(size=(0.3, 0.2, 0.1), cells=cells, origin=(1.0, -2.0, 0.5), split="five")
    kuhn = gm.box(size=(0.3, 0.2, 0.1), cells=cells, origin=(1.0, -2.0, 0.5))
    assert mesh.tet_count == 5 * np.prod(cells) and mesh.node_count == kuhn.node_count
    assert (mesh.volumes > 0).all() and mesh.volumes.sum() == pytest.approx(0.3 * 0.2 * 0.1, rel=1e-12)
    gm.check_conforming(mesh)
    counts = face_counts(mesh)
    assert set(np.unique(counts)) <= {1, 2} and (counts == 1).sum() == len(kuhn.boundary_faces)
    assert mesh.surface_trimesh().is_watertight


def test_split_reaches_beam_and_tensor_box():
    assert gm.beam(0.5, 0.1, 0.04, cells=(10, 4, 2), split="five").tet_count == 5 * 10 * 4 * 2
    graded = gm.tensor_box(gm.graded_axis(0, 1, 4, 0.0, 4.0), [0, 0.5, 1], [0, 1], split="five")
    assert graded.tet_count == 5 * 4 * 2 * 1 and graded.volumes.sum() == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(MeshError, match="split"):
        gm.box(split="six")


def test_box_rejects_bad_arguments():
    with pytest.raises(MeshError, match="box size"):
        gm.box(size=(1, 0, 1))
    with pytest.raises(MeshError, match="box cells"):
        gm.box(cells=(2, 2.5, 2))


# ------------------------------------------------------------------------------ sphere


@pytest.mark.parametrize("cells_across, bound", [(12, 0.02), (22, 0.006)])
def test_sphere(cells_across, bound):
    radius, center = 0.05, np.array([0.1, -0.2, 0.3])
    mesh = gm.sphere(radius, cells_across, center)
    assert (mesh.volumes > 0).all()
    # The boundary faces are chords of the sphere, so the volume is a little short, by O(h^2):
    # measured -1.55 % at 12 cells across and -0.48 % at 22; the bounds leave ~25 % headroom.
    error = mesh.volumes.sum() / (4 / 3 * np.pi * radius**3) - 1
    assert -bound < error < 0
    distance = np.linalg.norm(mesh.vertices[mesh.boundary_nodes] - center, axis=1)
    held_back = np.abs(distance - radius) > 1e-9 * radius
    # Measured: none at 12, 36 of 1748 at 22; held-back nodes stay within a fifth of a cell.
    assert held_back.mean() < 0.03
    assert (np.abs(distance - radius) < 0.2 * 2 * radius / cells_across).all()
    surface = mesh.surface_trimesh()
    assert surface.is_watertight and surface.euler_number == 2
    assert set(np.unique(face_counts(mesh))) <= {1, 2}


def test_sphere_tet_counts_match_cells_for_tet_count():
    mesh = gm.sphere(1.0, 12)
    assert 4000 < mesh.tet_count < 6000
    n = gm.cells_for_tet_count(5000, fill=np.pi / 6)
    assert n[0] == n[1] == n[2] and 10 <= n[0] <= 13


# ------------------------------------------------------------------------------ cells_for_tet_count


def test_cells_for_tet_count():
    assert gm.cells_for_tet_count(6000) == (10, 10, 10)
    cells = gm.cells_for_tet_count(20000, aspect=(10, 1, 1))
    assert 6 * np.prod(cells) == pytest.approx(20000, rel=0.15)
    assert cells[0] > 5 * cells[1] and cells[1] == cells[2]
    assert gm.cells_for_tet_count(1) == (1, 1, 1)
    with pytest.raises(MeshError, match="aspect"):
        gm.cells_for_tet_count(1000, aspect=(1, -1, 1))


# ------------------------------------------------------------------------------ validate


def test_validate_copies_and_converts():
    vertices = UNIT_TET.astype(np.float32)
    tets = np.array([[0, 1, 2, 3]], dtype=np.int64)
    mesh = gm.validate(vertices, tets)
    assert mesh.vertices.dtype == np.float64 and mesh.tets.dtype == np.int32
    vertices[0, 0] = 5.0
    assert mesh.vertices[0, 0] == 0.0
    assert mesh.volumes[0] == pytest.approx(1 / 6)


def test_validate_rejects_non_finite_vertex():
    vertices = np.tile(UNIT_TET, (2, 1))
    vertices[5, 1] = np.nan
    with pytest.raises(MeshError, match=r"vertices\[5\].*nan"):
        gm.validate(vertices, [[0, 1, 2, 3], [4, 5, 6, 7]])


def test_validate_rejects_degenerate_tet():
    vertices = np.vstack([UNIT_TET, [[0.5, 0.5, 0.0]]])  # vertex 4 lies in the plane of 0, 1, 2
    message = r"tets\[1\] is degenerate: volume 0 m\^3 \(vertices 0, 1, 2, 4\)"
    with pytest.raises(MeshError, match=message):
        gm.validate(vertices, [[0, 1, 2, 3], [0, 1, 2, 4]])


def test_validate_reorients_inverted_tet(caplog):
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 3]])
    with caplog.at_level(logging.WARNING, logger="gfem.mesh"):
        mesh = gm.validate(UNIT_TET, tets)
    assert "1 inverted" in caplog.text
    original = gm.TetMesh(UNIT_TET, tets).volumes
    assert original[1] < 0
    assert mesh.volumes[1] == pytest.approx(-original[1])
    assert sorted(mesh.tets[1]) == [0, 1, 2, 3]


@pytest.mark.parametrize("bad_index", [-1, 4])
def test_validate_rejects_out_of_range_index(bad_index):
    with pytest.raises(MeshError, match=r"tets\[1\].*outside \[0, 4\)"):
        gm.validate(UNIT_TET, [[0, 1, 2, 3], [0, 1, 2, bad_index]])


def test_validate_rejects_repeated_vertex():
    with pytest.raises(MeshError, match=r"tets\[0\].*same vertex twice"):
        gm.validate(UNIT_TET, [[0, 1, 1, 3]])


@pytest.mark.parametrize(
    "vertices, tets, name",
    [
        (UNIT_TET[:, :2], [[0, 1, 2, 3]], "vertices"),
        (UNIT_TET.astype(complex), [[0, 1, 2, 3]], "vertices"),
        (np.zeros((0, 3)), [[0, 1, 2, 3]], "vertices"),
        (UNIT_TET, [[0, 1, 2]], "tets"),
        (UNIT_TET, [[0.0, 1.0, 2.0, 3.0]], "tets"),
        (UNIT_TET, np.zeros((0, 4), dtype=int), "tets"),
    ],
)
def test_validate_names_the_bad_array(vertices, tets, name):
    with pytest.raises(MeshError, match=rf"^{name} "):
        gm.validate(vertices, tets)


def test_remove_unused_vertices():
    vertices = np.vstack([[[9.0, 9, 9]], UNIT_TET, [[7.0, 7, 7]]])
    kept, tets = gm.remove_unused_vertices(vertices, np.array([[1, 2, 3, 4]], dtype=np.int32))
    np.testing.assert_array_equal(kept, UNIT_TET)
    np.testing.assert_array_equal(tets, [[0, 1, 2, 3]])
    assert tets.dtype == np.int32


# ------------------------------------------------------------------------------ files


@pytest.fixture(scope="module")
def small_box() -> gm.TetMesh:
    return gm.box(size=(0.02, 0.01, 0.01), cells=(2, 1, 1))


@pytest.mark.parametrize(
    "name, file_format",
    [
        ("box.msh", "gmsh22"),
        ("box.msh", "gmsh"),
        ("box.vtk", None),
        ("box.vtu", None),
        ("box.mesh", "medit"),
        ("box.node", None),
        ("box.ele", None),
    ],
)
def test_load_round_trip(tmp_path, small_box, name, file_format):
    path = tmp_path / name
    # Writing the tetgen pair through either name produces both files.
    meshio.write(path, small_box.to_meshio(), file_format=file_format)
    loaded = gm.load(path)
    assert same_mesh(loaded, small_box)
    assert loaded.volumes.sum() == pytest.approx(small_box.volumes.sum(), rel=1e-12)


def test_save_then_load(tmp_path, small_box):
    small_box.save(tmp_path / "box.vtu")
    assert same_mesh(gm.load(tmp_path / "box.vtu"), small_box)


def test_load_keeps_only_used_tetra(tmp_path, small_box):
    # Triangles, a stray point and an inverted tet, as a mesher might write them.
    points = np.vstack([small_box.vertices, [[1.0, 1.0, 1.0]]])
    tets = small_box.tets.copy()
    tets[0] = tets[0, [1, 0, 2, 3]]
    cells = [("triangle", small_box.boundary_faces), ("tetra", tets)]
    meshio.write(tmp_path / "mixed.vtu", meshio.Mesh(points, cells))
    loaded = gm.load(tmp_path / "mixed.vtu")
    assert same_mesh(loaded, small_box)
    assert (loaded.volumes > 0).all()


def test_load_missing_file(tmp_path):
    with pytest.raises(MeshError, match="nowhere.msh"):
        gm.load(tmp_path / "nowhere.msh")
    (tmp_path / "half.node").write_text("0 3 0 0\n")
    with pytest.raises(MeshError, match=r"half\.ele does not exist"):
        gm.load(tmp_path / "half.node")


def test_load_file_without_tetra(tmp_path, small_box):
    skin = meshio.Mesh(small_box.vertices, [("triangle", small_box.boundary_faces)])
    meshio.write(tmp_path / "skin.vtu", skin)
    with pytest.raises(MeshError, match="no tetra cells.*triangle"):
        gm.load(tmp_path / "skin.vtu")


def test_load_unreadable_file(tmp_path):
    (tmp_path / "junk.msh").write_text("this is not gmsh\n")
    with pytest.raises(MeshError, match="junk.msh"):
        gm.load(tmp_path / "junk.msh")


# ------------------------------------------------------------------------------ surfaces


def test_from_surface_icosphere():
    surface = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    mesh = gm.from_surface(surface)
    assert (mesh.volumes > 0).all()
    # Measured -0.58 % at the default 20 cells across.
    assert mesh.volumes.sum() == pytest.approx(surface.volume, rel=0.02)
    distance = trimesh.proximity.closest_point(surface, mesh.vertices[mesh.boundary_nodes])[1]
    assert (distance < 1e-9).mean() > 0.97
    assert mesh.surface_trimesh().is_watertight


def test_from_surface_box_fits_exactly():
    surface = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    mesh = gm.from_surface(surface, cells_across=15)
    assert (mesh.volumes > 0).all()
    assert mesh.volumes.sum() == pytest.approx(surface.volume, rel=1e-9)
    np.testing.assert_allclose(mesh.bounds, surface.bounds, atol=1e-12)


def test_from_surface_without_snap_is_a_staircase():
    surface = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    mesh = gm.from_surface(surface, cell_size=0.25, snap=False)
    cube_count = mesh.tet_count // 6
    assert mesh.volumes.sum() == pytest.approx(cube_count * 0.25**3, rel=1e-12)


def test_from_surface_rejects_open_surface():
    surface = trimesh.creation.icosphere(subdivisions=2)
    surface.update_faces(np.arange(len(surface.faces)) >= 3)
    with pytest.raises(MeshError, match=r"not closed \(watertight\): \d+ boundary edges"):
        gm.from_surface(surface)


def test_from_surface_rejects_non_finite_surface():
    surface = trimesh.creation.box()
    vertices = surface.vertices.copy()
    vertices[2, 0] = np.inf
    with pytest.raises(MeshError, match=r"vertices\[2\]"):
        gm.from_surface(trimesh.Trimesh(vertices, surface.faces, process=False))


@pytest.mark.parametrize("suffix", [".stl", ".obj"])
def test_load_surface_file(tmp_path, suffix):
    surface = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    path = tmp_path / f"organ{suffix}"
    surface.export(path)
    mesh = gm.load(path)
    assert (mesh.volumes > 0).all()
    assert mesh.volumes.sum() == pytest.approx(surface.volume, rel=0.02)
    assert gm.from_surface(str(path), cells_across=10).tet_count < mesh.tet_count


def test_pinched_cubes_are_filled():
    # Two cubes touching only along an edge, and two touching only at a corner.
    keep = np.zeros((4, 4, 4), dtype=bool)
    keep[0, 0, 0] = keep[1, 1, 0] = True
    keep[3, 3, 3] = keep[2, 2, 2] = True
    vertices, tets = lattice.voxel_mesh(np.zeros(3), 1.0, keep)
    surface = gm.validate(vertices, tets).surface_trimesh()
    assert surface.is_watertight
    edges = np.sort(surface.edges, axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()
