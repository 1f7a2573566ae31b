"""The scene loader under random and malformed input (hypothesis), its round trip, and one
explicit test per class of bad input: each is refused with a GfemError naming the field.

Meshes are kept tiny (resolution 200 or less), so the whole file runs in well under a minute.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path
import re
import textwrap
import time

from hypothesis import given, HealthCheck, settings, strategies as st
import meshio
import numpy as np
import pytest
import trimesh
import yaml

from gfem_sim.errors import GfemError, MaterialError, SceneError
import gfem_sim.mesh as gm
from gfem_sim.scene import BUILTIN_SCENES, DATA_PATH_ENV, MAX_SCENE_BYTES, safe_yaml
from gfem_sim.scene import scene as scene_module
from gfem_sim.scene.scene import load_scene

RES = 200  # target tet count for every fuzzed load: building the mesh is the cost
FUZZ = settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(autouse=True)
def _no_data_path(monkeypatch):
    monkeypatch.delenv(DATA_PATH_ENV, raising=False)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _write(folder: Path, content, name: str = "scene.yaml") -> Path:
    path = folder / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(textwrap.dedent(content))
    else:
        path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def _load_or_gfem_error(path: Path, resolution=RES):
    """load_scene, where only a GfemError may come out (anything else fails the test)."""
    try:
        return load_scene(path, resolution=resolution)
    except GfemError as exc:
        assert str(exc), "an error without a message"
        return exc


def _builtin_dict(name: str) -> dict:
    return safe_yaml.read_yaml(name)[0]


BUILTIN_DICTS = {name: _builtin_dict(name) for name in BUILTIN_SCENES}

# -- strategies ------------------------------------------------------------------------------

FIELD_NAMES = sorted(scene_module._TOP_KEYS | {
    "type", "length", "width", "height", "size", "origin", "remove", "grading", "focus", "ratio", "radius",
    "center", "path", "cells_across", "model", "youngs_modulus", "poisson_ratio", "density", "tensile_strength",
    "box", "sphere", "slab", "min", "max", "axis", "end", "thickness", "components", "region", "velocity",
    "shape", "position", "orientation", "stiffness", "kind", "nodes", "a", "b", "grid", "preset", "cycles"})
SPECIAL = [float("nan"), float("inf"), float("-inf"), 10**400, -(10**400), 2**63, -1, 0, 0.5, -1.0, 1e308, -1e308,
           5e-324, 1e-300, "", "x", "5k", "beam", "box", "sphere", "file", "z", "min", "auto", None, True, False,
           [], {}, [1, 2], [0.0, 0.0], [1.0, 1.0, 1.0], [[1, 2, 3]], {"box": {}}]
scalars = (st.none() | st.booleans() | st.integers() | st.integers(min_value=-(10**500), max_value=10**500)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8) | st.sampled_from(SPECIAL).map(copy.deepcopy))
keys = st.sampled_from(FIELD_NAMES) | st.text(max_size=6) | st.integers(-3, 3) | st.none() | st.booleans()
garbage = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(keys, inner, max_size=4),
                       max_leaves=12)
documents = st.dictionaries(st.sampled_from(sorted(scene_module._TOP_KEYS)) | keys, garbage, max_size=8)


def _paths(node, prefix=()):
    """Every (container path, key) in a nested dict/list document."""
    out = []
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return out
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(_paths(v, prefix + (k,)))
    return out


def _at(doc, path):
    for k in path:
        doc = doc[k]
    return doc


@st.composite
def mutated_builtins(draw):
    """A built-in scene with 1 to 3 of: a key deleted, a value replaced by garbage or an
    out-of-range number, an unknown key added."""
    doc = copy.deepcopy(BUILTIN_DICTS[draw(st.sampled_from(BUILTIN_SCENES))])
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _at(doc, path[:-1]), path[-1]
        op = draw(st.sampled_from(["delete", "replace", "replace", "special", "scale", "add"]))
        if op == "delete":
            del parent[key]
        elif op == "replace":
            parent[key] = draw(garbage)
        elif op == "special":
            parent[key] = copy.deepcopy(draw(st.sampled_from(SPECIAL)))
        elif op == "scale" and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
            factor = draw(st.sampled_from([-1, 0, 1e-12, 1e12, 1e300, 10**30]))
            try:
                parent[key] = parent[key] * factor
            except OverflowError:  # a huge int times a float
                parent[key] = 10**400
        elif op == "add" and isinstance(parent, dict):
            parent[draw(keys)] = draw(garbage)
    return doc


# -- (a) random and mutated documents ----------------------------------------------------------


@FUZZ
@given(doc=documents)
def test_random_documents_raise_only_gfem_errors(workdir, doc):
    _load_or_gfem_error(_write(workdir, doc))  # a Scene (rarely) or a GfemError, nothing else


@FUZZ
@given(doc=mutated_builtins())
def test_mutated_builtin_scenes_raise_only_gfem_errors(workdir, doc):
    _load_or_gfem_error(_write(workdir, doc))


@settings(FUZZ, max_examples=60)
@given(doc=mutated_builtins(), resolution=st.sampled_from([6, 60, "5k", 0, -5, 2.5, "tiny", None, [200], 10**30]))
def test_mutated_resolution_field_raises_only_gfem_errors(workdir, doc, resolution):
    """The file's own resolution field (fuzzed) is checked even when the caller overrides it."""
    doc["resolution"] = resolution
    _load_or_gfem_error(_write(workdir, doc))


YAML_TOKENS = ["{", "}", "[", "]", ": ", ",", "- ", "\n", "  ", "&a ", "*a ", "&b [*a, *a] ", "<<: *a\n", "? ",
               "mesh", "type", "box", "material", "size", "1.0e4", ".nan", "-.inf", "'", '"', "|", ">", "# c\n",
               "%YAML 1.2\n", "---\n", "...\n", "!!binary ", "!!python/object/apply:os.system ", "!foo ",
               "2001-13-45", "2001-02-30 25:61:61", "!!timestamp ", "!!set ", "!!int ", "!!float ", "0x", "0o9",
               "~", "\t", "\x00", "\ufeff", "é"]


@FUZZ
@given(text=st.lists(st.sampled_from(YAML_TOKENS), max_size=40).map("".join))
def test_yaml_token_soup_raises_only_gfem_errors(workdir, text):
    _load_or_gfem_error(_write(workdir, text.encode("utf-8", "surrogatepass")))


# -- (b) random bytes ----------------------------------------------------------------------------


@FUZZ
@given(content=st.binary(max_size=512))
def test_random_bytes_raise_only_scene_errors(workdir, content):
    with pytest.raises(SceneError):
        load_scene(_write(workdir, content), resolution=RES)


# -- (c) round trips -----------------------------------------------------------------------------


def _same_scene(a, b):
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.tets, b.mesh.tets)
    assert a.material == b.material
    assert np.array_equal(a.fixed_mask, b.fixed_mask) and np.array_equal(a.constrained, b.constrained)
    assert (a.name, a.dt, a.steps, a.solver, a.metrics, a.resolution) == (b.name, b.dt, b.steps, b.solver, b.metrics, b.resolution)
    assert np.array_equal(a.gravity, b.gravity)
    assert (a.fixed_velocity is None) == (b.fixed_velocity is None)
    if a.fixed_velocity is not None:
        assert np.array_equal(a.fixed_velocity, b.fixed_velocity)
    assert len(a.tools) == len(b.tools) and sorted(a.probes) == sorted(b.probes)


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_builtin_round_trip(tmp_path, name):
    first = load_scene(name, resolution=RES)
    path = _write(tmp_path, yaml.safe_dump(first.source, sort_keys=False), f"{name}.yaml")
    again = load_scene(path, resolution=RES)
    _same_scene(first, again)
    assert again.source == first.source  # the file's own resolution knob ("5k") included


positive = st.floats(0.02, 2.0)


@settings(FUZZ, max_examples=25)
@given(size=st.tuples(positive, positive, positive), nu=st.floats(-0.99, 0.499), E=st.floats(1.0, 1e10),
       model=st.sampled_from(["corotated", "stvk", "neohookean"]), axis=st.sampled_from("xyz"),
       resolution=st.integers(6, 150))
def test_generated_scene_round_trip(workdir, size, nu, E, model, axis, resolution):
    doc = {"name": "gen", "mesh": {"type": "box", "size": list(size)},
           "material": {"model": model, "youngs_modulus": E, "poisson_ratio": nu, "density": 1000.0},
           "fixed": [{"slab": {"axis": axis, "end": "min", "thickness": 1e-9}}], "resolution": resolution}
    try:
        first = load_scene(_write(workdir, doc))
    except SceneError as exc:  # only an extreme aspect ratio may be refused
        assert "too extreme" in str(exc)
        return
    second = load_scene(_write(workdir, yaml.safe_dump(first.source), "again.yaml"))
    _same_scene(first, second)


# -- (d) each class of bad input names its field -------------------------------------------------

BASE = {
    "name": "t",
    "mesh": {"type": "box", "size": [0.1, 0.1, 0.1]},
    "material": {"model": "neohookean", "youngs_modulus": 1.0e4, "poisson_ratio": 0.4, "density": 1000.0},
    "fixed": [{"slab": {"axis": "z", "end": "min", "thickness": 1.0e-6}}],
    "resolution": 60,
}


def _with(path: str, value=None, delete=False) -> dict:
    doc = copy.deepcopy(BASE)
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    parent = _at(doc, keys[:-1])
    if delete:
        del parent[keys[-1]]
    else:
        parent[keys[-1]] = value
    return doc


def test_base_scene_loads(tmp_path):
    assert load_scene(_write(tmp_path, BASE)).mesh.tet_count > 0


@pytest.mark.parametrize("path,message", [
    ("mesh", r"scene\.mesh is missing"),
    ("material", r"scene\.material is missing"),
    ("mesh.type", r"mesh\.type is missing"),
    ("mesh.size", r"mesh\.size is missing"),
    ("fixed.0.slab.axis", r"fixed\[0\]\.slab\.axis is missing"),
    ("fixed.0.slab.thickness", r"fixed\[0\]\.slab\.thickness is missing"),
])
def test_missing_fields(tmp_path, path, message):
    with pytest.raises(SceneError, match=message):
        load_scene(_write(tmp_path, _with(path, delete=True)))


@pytest.mark.parametrize("path,value,message", [
    ("material.youngs_modulus", "stiff", r"material\.youngs_modulus must be a finite number, got 'stiff'"),
    ("material.youngs_modulus", True, r"material\.youngs_modulus must be a finite number"),
    ("material.model", ["neo"], r"material\.model is \['neo'\]; allowed"),  # was a TypeError (unhashable)
    ("material.model", {"a": 1}, r"material\.model is"),
    ("mesh", [1, 2], r"mesh must be a mapping, got list"),
    ("mesh.type", ["box"], r"mesh\.type must be a string"),  # was a silent fall-through
    ("mesh.size", "big", r"mesh\.size must be a list of 3 numbers"),
    ("mesh.size", [0.1, "a", 0.1], r"mesh\.size\[1\] must be a number"),
    ("fixed", {"slab": {}}, r"fixed must be a list"),
    ("fixed.0.slab.axis", ["z"], r"fixed\[0\]\.slab\.axis must be a string"),  # was a TypeError
    ("fixed.0.components", [["x"]], r"fixed\[0\]\.components must be a non-empty list"),  # was a TypeError
    ("metrics", [["pieces"]], r"metrics must be a list drawn from"),  # was a TypeError
    ("solver", {"name": ["direct"]}, r"solver\.name must be a string"),  # was a TypeError
    ("solver", {"name": "multigrid", "cycles": "many"}, r"solver\.cycles must be a number"),
    ("solver", {"name": "pcg", "tol": -1}, r"solver\.tol must be >= 0"),
    ("solver", {"name": "multigrid", "smoother": "magic"}, r"solver\.smoother is 'magic'; allowed"),
    ("name", [1], r"name must be a string"),
    ("description", {"x": 1}, r"description must be a string"),
    ("steps", 2.5, r"steps must be an integer"),
    ("gravity", [0, 0, "down"], r"gravity\[2\] must be a number"),
    ("tools", [{"shape": ["sphere"], "radius": 0.01, "position": [0, 0, 0]}], r"tools\[0\]\.shape must be a string"),
    ("probes", {1: {"kind": "force", "axis": "z", "nodes": {"box": {"min": [0, 0, 0], "max": [1, 1, 1]}}}},
     r"probe names must be strings"),
])
def test_wrong_types(tmp_path, path, value, message):
    with pytest.raises((SceneError, MaterialError), match=message):
        load_scene(_write(tmp_path, _with(path, value)))


@pytest.mark.parametrize("path,value,message", [
    ("material.poisson_ratio", 0.5, r"material\.poisson_ratio is 0\.5; it must be in \(-1, 0\.5\)"),
    ("material.poisson_ratio", 0.7, r"material\.poisson_ratio is 0\.7; it must be in \(-1, 0\.5\)"),
    ("material.poisson_ratio", -1.0, r"material\.poisson_ratio is -1\.0; it must be in \(-1, 0\.5\)"),
    ("material.youngs_modulus", 0, r"material\.youngs_modulus is 0 Pa; it must be > 0"),
    ("material.youngs_modulus", -5.0, r"material\.youngs_modulus is -5\.0 Pa; it must be > 0"),
    ("material.youngs_modulus", float("nan"), r"material\.youngs_modulus must be a finite number, got nan"),
    ("material.youngs_modulus", float("inf"), r"material\.youngs_modulus must be a finite number, got inf"),
    ("material.youngs_modulus", 10**400, r"material\.youngs_modulus must be a finite number"),  # was OverflowError
    ("material.density", 0, r"material\.density is 0 kg/m\^3; it must be > 0"),
    ("material.tensile_strength", -1.0, r"material\.tensile_strength is -1\.0 Pa; it must be > 0"),
    ("material.rayleigh_alpha", -0.1, r"material\.rayleigh_alpha is -0\.1; it must be >= 0"),
    ("material", {"youngs_modulus": 1e308, "poisson_ratio": 0.4999999}, r"material\.youngs_modulus .* must be finite"),
    ("mesh.size", [0.1, -0.1, 0.1], r"mesh\.size must be positive"),
    ("mesh.size", [1e6, 1e-6, 1.0], r"mesh: side ratios .* too extreme"),  # was a 10^7-tet mesh, at resolution 60
    ("mesh.origin", [0, 0, 10**400], r"mesh\.origin\[2\] is out of range"),  # was OverflowError
    ("mesh.origin", [0, 0, 1e300], r"mesh\.origin is .*; mesh coordinates must be within \+-1e\+06 m"),
    ("mesh.size", [0.1, 1e-300, 0.1], r"mesh\.size\[1\] is 1e-300 m; mesh lengths must be in \[1e-09, 1e\+06\] m"),
    ("resolution", 10**12, r"resolution must be <= 20000000"),
    ("resolution", 1e300, r"resolution must be <= 20000000"),
    ("resolution", 3, r"resolution must be >= 6"),
    ("dt", 0, r"dt must be > 0"),
    ("dt", float("nan"), r"dt must be finite"),
    ("fixed.0.slab.thickness", -1, r"fixed\[0\]\.slab\.thickness must be >= 0"),
    ("fixed.0.slab.thickness", 1.0, r"fixed/moving regions hold every node"),
])
def test_out_of_range_values(tmp_path, path, value, message):
    with pytest.raises((SceneError, MaterialError), match=message):
        load_scene(_write(tmp_path, _with(path, value)))


def test_unknown_keys_of_mixed_types_are_named(tmp_path):
    doc = copy.deepcopy(BASE)
    doc[1] = "a"  # YAML keys need not be strings; sorting them with 'fixd' was a TypeError
    doc["fixd"] = []
    with pytest.raises(SceneError, match=r"scene: unknown field\(s\) \['1', 'fixd'\]"):
        load_scene(_write(tmp_path, doc))


def _mesh_scene(tmp_path, mesh_name: str, **extra) -> Path:
    return _write(tmp_path, {**BASE, "mesh": {"type": "file", "path": mesh_name, **extra}})


UNIT_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


def test_degenerate_tet_file(tmp_path):
    points = np.vstack([UNIT_TET, [[0.5, 0.5, 0.0]]])  # vertex 4 in the plane of 0, 1, 2
    meshio.write(tmp_path / "flat.msh", meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3], [0, 1, 2, 4]]))]),
                 file_format="gmsh22")
    with pytest.raises(SceneError, match=r"mesh\.path 'flat\.msh': mesh file .* tets\[1\] is degenerate"):
        load_scene(_mesh_scene(tmp_path, "flat.msh"))


def test_inverted_tet_file(tmp_path):
    # Listed in the other vertex order only: reoriented (with a warning), it loads.
    points = np.vstack([UNIT_TET, [[0.0, 0.0, -1.0]]])
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4]])  # the second is inverted as listed
    meshio.write(tmp_path / "listed.vtu", meshio.Mesh(points, [("tetra", tets)]))
    scene = load_scene(_write(tmp_path, {**BASE, "mesh": {"type": "file", "path": "listed.vtu"}, "fixed": []}))
    assert (scene.mesh.volumes > 0).all()
    # Folded: the apex of the second tet dragged across the shared face, so the reoriented tet
    # overlaps the first.
    points[4] = [0.2, 0.2, 0.5]
    meshio.write(tmp_path / "folded.vtu", meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3], [0, 2, 1, 4]]))]))
    with pytest.raises(SceneError, match=r"mesh\.path 'folded\.vtu': .*tets\[0\] and tets\[1\] overlap"):
        load_scene(_mesh_scene(tmp_path, "folded.vtu"))


def test_non_closed_surface(tmp_path):
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.export(tmp_path / "closed.obj")
    open_box = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    open_box.export(tmp_path / "open.obj")
    assert load_scene(_mesh_scene(tmp_path, "closed.obj", cells_across=3)).mesh.tet_count > 0
    with pytest.raises(SceneError, match=r"mesh\.path 'open\.obj': surface .*open\.obj is not closed \(watertight\)"):
        load_scene(_mesh_scene(tmp_path, "open.obj", cells_across=3))
    with pytest.raises(SceneError, match=r"mesh\.cells_across must be <= 400"):
        load_scene(_mesh_scene(tmp_path, "closed.obj", cells_across=10**6))
    with pytest.raises(SceneError, match=r"mesh\.cells_across applies to surface files"):
        load_scene(_mesh_scene(tmp_path, "closed.msh", cells_across=3))


def test_unreadable_mesh_file(tmp_path):
    (tmp_path / "junk.msh").write_bytes(os.urandom(200))
    with pytest.raises(SceneError, match=r"mesh\.path 'junk\.msh'"):
        load_scene(_mesh_scene(tmp_path, "junk.msh"))


# -- YAML safety -------------------------------------------------------------------------------


def test_loader_is_a_safe_loader():
    assert issubclass(safe_yaml._SceneLoader, yaml.SafeLoader)
    assert not issubclass(safe_yaml._SceneLoader, (yaml.FullLoader, yaml.UnsafeLoader))


@pytest.mark.parametrize("tag", ["!!python/object/apply:os.system ['touch {marker}']",
                                 "!!python/object:pathlib.Path {{}}",
                                 "!!python/name:os.system",
                                 "!!python/module:os",
                                 "!custom {{a: 1}}"])
def test_object_tags_are_refused(tmp_path, tag):
    marker = tmp_path / "marker"
    text = yaml.safe_dump(BASE) + f"steps: {tag.format(marker=marker)}\n"
    with pytest.raises(SceneError, match="not valid YAML .*only plain data"):
        load_scene(_write(tmp_path, text))
    assert not marker.exists()


def test_alias_bomb_is_refused_fast(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    start = time.perf_counter()
    with pytest.raises(SceneError, match=r"more than 20000 YAML nodes once aliases are expanded"):
        load_scene(_write(tmp_path, "\n".join(lines) + "\n"))
    assert time.perf_counter() - start < 2.0
    merge_bomb = ["m0: &m0 {k0: 1, k1: 2, k2: 3, k3: 4}"]
    merge_bomb += [f"m{i}: &m{i} {{<<: [{', '.join([f'*m{i - 1}'] * 9)}]}}" for i in range(1, 12)]
    with pytest.raises(SceneError, match=r"aliases are expanded"):
        load_scene(_write(tmp_path, "\n".join(merge_bomb) + "\n"))


def test_recursive_alias_and_deep_nesting_are_refused(tmp_path):
    with pytest.raises(SceneError, match="recursive alias"):
        load_scene(_write(tmp_path, "mesh: &m [1, *m]\n"))
    with pytest.raises(SceneError, match="nested more than 64 levels"):
        load_scene(_write(tmp_path, "mesh: " + "[" * 100 + "]" * 100 + "\n"))
    with pytest.raises(SceneError, match="nested more than 64 levels"):  # stopped before recursion runs out
        load_scene(_write(tmp_path, "mesh: " + "[" * 50_000 + "\n"))


def test_too_many_nodes_is_refused_while_parsing(tmp_path):
    # Under 1 MiB but 300k nodes: composition stops at node 20001 (the message says so: not
    # "once aliases are expanded"), so a large file costs a fraction of a second, not 15 s.
    with pytest.raises(SceneError, match=r"more than 20000 YAML nodes$"):
        load_scene(_write(tmp_path, b"mesh: [" + b"1, " * 300_000 + b"1]\n"))


def test_modest_anchors_still_work(tmp_path):
    text = yaml.safe_dump({k: v for k, v in BASE.items() if k != "fixed"}) + textwrap.dedent("""
        fixed:
          - &bottom {slab: {axis: z, end: min, thickness: 1.0e-6}}
        moving:
          - {region: *bottom, velocity: [0.0, 0.0, 0.1]}
        """)
    scene = load_scene(_write(tmp_path, text))
    assert scene.constrained.any() and scene.fixed_velocity[:, 2].max() == 0.1


def test_large_file_is_refused_before_parsing(tmp_path):
    path = _write(tmp_path, yaml.safe_dump(BASE) + "#" * MAX_SCENE_BYTES + "\n")
    with pytest.raises(SceneError, match=rf"is {path.stat().st_size} bytes; at most {MAX_SCENE_BYTES} are read"):
        load_scene(path)


@pytest.mark.parametrize("content,message", [
    (b"mesh: \x80\x81\xfe garbage\n", "not valid YAML"),  # not UTF-8
    (b"\xff\xfe\x00\xd8", "not valid YAML"),  # a UTF-16 BOM, then a lone surrogate
    ("description: 2001-13-45\n".encode(), "not valid YAML: ValueError"),  # a bad timestamp was a ValueError
    (b"", "must be a YAML mapping"),
    (b"a: 1\n---\nb: 2\n", "not valid YAML"),
])
def test_undecodable_and_odd_files(tmp_path, content, message):
    with pytest.raises(SceneError, match=message):
        load_scene(_write(tmp_path, content))


# -- (e) mesh paths stay inside the allowed folders ----------------------------------------------


@pytest.fixture
def layout(tmp_path):
    """tmp/scenes/ (the scene's folder, with sub/), tmp/outside/ and tmp/data/, each with a cube."""
    cube = gm.box((0.1, 0.1, 0.1), (2, 2, 2))
    folders = {name: tmp_path / name for name in ("scenes", "outside", "data")}
    (folders["scenes"] / "sub").mkdir(parents=True)
    for folder in (folders["outside"], folders["data"]):
        folder.mkdir()
    for folder in (folders["scenes"], folders["scenes"] / "sub", folders["outside"], folders["data"]):
        cube.save(folder / "cube.msh")
    cube.save(folders["data"] / "datacube.vtu")
    return folders


def _scene_with_mesh(layout, path) -> Path:
    return _write(layout["scenes"], {**BASE, "mesh": {"type": "file", "path": str(path)}})


def test_mesh_next_to_scene_and_below_it(layout):
    assert load_scene(_scene_with_mesh(layout, "cube.msh")).mesh.tet_count == 48
    assert load_scene(_scene_with_mesh(layout, "sub/cube.msh")).mesh.tet_count == 48
    assert load_scene(_scene_with_mesh(layout, "sub/../cube.msh")).mesh.tet_count == 48
    assert load_scene(_scene_with_mesh(layout, layout["scenes"] / "sub" / "cube.msh")).mesh.tet_count == 48


@pytest.mark.parametrize("path", ["../outside/cube.msh", "sub/../../outside/cube.msh", "OUTSIDE_ABSOLUTE",
                                  "/etc/passwd.msh"])
def test_mesh_path_escapes_are_refused(layout, path):
    path = str(layout["outside"] / "cube.msh") if path == "OUTSIDE_ABSOLUTE" else path
    with pytest.raises(SceneError, match=rf"mesh\.path '{re.escape(path)}' resolves to .*outside the allowed folders "
                                         rf"\({re.escape(str(layout['scenes'].resolve()))}\)"):
        load_scene(_scene_with_mesh(layout, path))


def test_symlink_pointing_outside_is_refused(layout):
    (layout["scenes"] / "link.msh").symlink_to(layout["outside"] / "cube.msh")
    (layout["scenes"] / "linkdir").symlink_to(layout["outside"], target_is_directory=True)
    for path in ("link.msh", "linkdir/cube.msh"):
        with pytest.raises(SceneError, match=rf"mesh\.path '{path}' resolves to .*outside.*outside the allowed folders"):
            load_scene(_scene_with_mesh(layout, path))
    # a symlink that stays inside is fine
    (layout["scenes"] / "inside.msh").symlink_to(layout["scenes"] / "sub" / "cube.msh")
    assert load_scene(_scene_with_mesh(layout, "inside.msh")).mesh.tet_count == 48


def test_tetgen_partner_outside_is_refused(layout):
    gm.box((0.1, 0.1, 0.1), (2, 2, 2)).to_meshio().write(layout["outside"] / "t.node")
    (layout["scenes"] / "t.node").symlink_to(layout["scenes"] / "sub" / "cube.msh")  # inside...
    (layout["scenes"] / "t.ele").symlink_to(layout["outside"] / "t.ele")  # ...but its partner is not
    with pytest.raises(SceneError, match=r"mesh\.path 't\.node': t\.ele resolves to .*outside the allowed folders"):
        load_scene(_scene_with_mesh(layout, "t.node"))


def test_data_path_allows_more_folders(layout, monkeypatch, tmp_path):
    absolute = layout["data"] / "datacube.vtu"
    with pytest.raises(SceneError, match="outside the allowed folders"):
        load_scene(_scene_with_mesh(layout, absolute))
    with pytest.raises(SceneError, match=r"mesh\.path 'datacube\.vtu': no such file"):
        load_scene(_scene_with_mesh(layout, "datacube.vtu"))
    monkeypatch.setenv("GFEM_DATA_PATH", os.pathsep.join([str(tmp_path / "missing"), "", str(layout["data"])]))
    assert load_scene(_scene_with_mesh(layout, absolute)).mesh.tet_count == 48
    assert load_scene(_scene_with_mesh(layout, "datacube.vtu")).mesh.tet_count == 48  # looked up there too
    assert load_scene(_scene_with_mesh(layout, "cube.msh")).mesh.tet_count == 48  # the scene's folder first
    # the data folder's own escapes and symlinks out are still refused, naming every allowed folder
    (layout["data"] / "out.msh").symlink_to(layout["outside"] / "cube.msh")
    allowed = rf"\({re.escape(str(layout['scenes'].resolve()))}, .*{re.escape(str(layout['data'].resolve()))}\)"
    for path in (layout["data"] / "out.msh", layout["data"] / ".." / "outside" / "cube.msh", "out.msh"):
        with pytest.raises(SceneError, match=rf"outside the allowed folders {allowed}"):
            load_scene(_scene_with_mesh(layout, path))


@pytest.mark.parametrize("value,message", [
    (5, r"mesh\.path must be a non-empty string"),
    ("", r"mesh\.path must be a non-empty string"),
    (["cube.msh"], r"mesh\.path must be a non-empty string"),
    ("cu\0be.msh", r"mesh\.path .* contains a NUL character"),
    ("x" * 5000 + ".msh", r"mesh\.path .*(cannot be resolved|no such file)"),
])
def test_bad_mesh_path_values(layout, value, message):
    with pytest.raises(SceneError, match=message):
        load_scene(_write(layout["scenes"], {**BASE, "mesh": {"type": "file", "path": value}}))


def test_builtin_scenes_use_no_mesh_files():
    assert all(d["mesh"]["type"] != "file" for d in BUILTIN_DICTS.values())
    assert all(math.isfinite(load_scene(name, resolution=60 if name != "charpy" else RES).dt) for name in BUILTIN_SCENES)
