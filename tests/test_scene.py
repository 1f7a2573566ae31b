"""Scenes: built-ins load at every resolution knob, bad files are refused naming the field."""

import textwrap

import numpy as np
import pytest

from gfem_sim import Material, MaterialError, SceneError
from gfem_sim.scene import BUILTIN_SCENES, select_nodes
from gfem_sim.scene.scene import load_scene


@pytest.mark.parametrize("name", ["cantilever", "hanging_sphere", "block"])
def test_builtin_scenes_load_and_scale(name):
    assert name in BUILTIN_SCENES
    small = load_scene(name, resolution="5k")
    assert 3_000 < small.mesh.tet_count < 7_000
    assert small.fixed_mask.any() and not small.fixed_mask.all()
    medium = load_scene(name, resolution="35k")
    assert 25_000 < medium.mesh.tet_count < 45_000


def test_hanging_sphere_is_the_papers_setting():
    scene = load_scene("hanging_sphere")
    assert scene.material.poisson_ratio == 0.48
    top = scene.mesh.vertices[scene.fixed_mask]
    assert top[:, 2].min() > 0.07  # a cap at the top, nothing else


def _write(tmp_path, text):
    path = tmp_path / "scene.yaml"
    path.write_text(textwrap.dedent(text))
    return path


BASE = """
name: test
mesh: {type: box, size: [0.1, 0.1, 0.1]}
material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.4, density: 1000}
fixed: [{slab: {axis: z, end: min, thickness: 1.0e-6}}]
resolution: 600
"""


def test_a_scene_file_loads(tmp_path):
    scene = load_scene(_write(tmp_path, BASE))
    assert scene.name == "test" and scene.mesh.tet_count > 300
    assert scene.material.youngs_modulus == 1.0e4  # YAML 1.2 float, not the string '1.0e4'


def test_mesh_split_sets_the_tets_per_cell(tmp_path):
    for split, per_cell in (("kuhn", 6), ("five", 5)):
        mesh = load_scene(_write(tmp_path, BASE.replace("type: box,", f"type: box, split: {split},"))).mesh
        cells = np.prod([len(np.unique(mesh.vertices[:, i])) - 1 for i in range(3)])
        assert mesh.tet_count == per_cell * cells and abs(mesh.tet_count / 600 - 1) < 0.1  # the target still holds


@pytest.mark.parametrize("change,field", [
    (("fixed: [", "fixd: ["), "fixd"),
    (("youngs_modulus: 1.0e4", "youngs_modulus: -5"), "youngs_modulus"),
    (("youngs_modulus: 1.0e4", "youngs_modulus: stiff"), "youngs_modulus"),
    (("poisson_ratio: 0.4", "poisson_ratio: 0.5"), "poisson_ratio"),
    (("density: 1000", "density: 0"), "density"),
    (("model: neohookean", "model: jelly"), "material.model"),
    (("size: [0.1, 0.1, 0.1]", "size: [0.1, 0.1]"), "mesh.size"),
    (("type: box", "type: blob"), "mesh.type"),
    (("axis: z", "axis: w"), "fixed[0].slab.axis"),
    (("resolution: 600", "resolution: huge"), "resolution"),
    (("type: box,", "type: box, split: six,"), "mesh.split"),
    (("mesh: {type: box, size: [0.1, 0.1, 0.1]}\n", ""), "mesh"),
])
def test_bad_fields_are_named(tmp_path, change, field):
    text = BASE.replace(*change)
    with pytest.raises((SceneError, MaterialError), match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scene(_write(tmp_path, text))


def test_bad_files(tmp_path):
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(tmp_path / "missing.yaml")
    with pytest.raises(SceneError, match="unknown scene"):
        load_scene("no_such_scene")
    with pytest.raises(SceneError, match="not valid YAML"):
        load_scene(_write(tmp_path, "mesh: [unclosed"))
    with pytest.raises(SceneError, match="mapping"):
        load_scene(_write(tmp_path, "- a\n- b\n"))
    # Only data is loaded: a YAML tag that would build a Python object is refused.
    with pytest.raises(SceneError, match="not valid YAML"):
        load_scene(_write(tmp_path, BASE + "steps: !!python/object/apply:os.system ['echo hi']\n"))
    missing_mesh = BASE.replace("{type: box, size: [0.1, 0.1, 0.1]}", "{type: file, path: nowhere.msh}")
    with pytest.raises(SceneError, match="nowhere.msh"):
        load_scene(_write(tmp_path, missing_mesh))


def test_mesh_file_scene(tmp_path):
    import gfem_sim.mesh as mesh

    mesh.box((0.1, 0.1, 0.1), (3, 3, 3)).save(tmp_path / "cube.msh")
    text = BASE.replace("{type: box, size: [0.1, 0.1, 0.1]}", "{type: file, path: cube.msh}")
    assert load_scene(_write(tmp_path, text)).mesh.tet_count == 162


def test_region_selectors():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0.5]], float)
    assert select_nodes(v, {"box": {"min": [0.4, 0.4, 0.4], "max": [1, 1, 1]}}).tolist() == [0, 0, 0, 0, 1]
    assert select_nodes(v, {"sphere": {"center": [0, 0, 0], "radius": 0.1}}).tolist() == [1, 0, 0, 0, 0]
    assert select_nodes(v, {"slab": {"axis": "x", "end": "max", "thickness": 0.1}}).tolist() == [0, 1, 0, 0, 0]
    with pytest.raises(SceneError, match="exactly one"):
        select_nodes(v, {"box": {}, "sphere": {}})
    with pytest.raises(SceneError, match="radius"):
        select_nodes(v, {"sphere": {"center": [0, 0, 0], "radius": -1}})


@pytest.mark.parametrize("kwargs,field", [
    ({"youngs_modulus": 0.0}, "youngs_modulus"),
    ({"youngs_modulus": float("nan")}, "youngs_modulus"),
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"poisson_ratio": -1.0}, "poisson_ratio"),
    ({"density": -1.0}, "density"),
    ({"rayleigh_beta": -0.1}, "rayleigh_beta"),
    ({"model": "rubber"}, "model"),
])
def test_material_ranges(kwargs, field):
    with pytest.raises(MaterialError, match=field):
        Material(**kwargs)
