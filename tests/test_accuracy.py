"""The README's accuracy examples, run as it writes them, and the accuracy warnings: cells across a
contact patch and across a beam, against the measured limits (docs/accuracy.md)."""

import json
from pathlib import Path
import shlex
import subprocess
import sys

import numpy as np
import pytest

import gfem_sim.mesh as gm
from gfem_sim.accuracy import (MIN_BENDING_CELLS, MIN_CONTACT_CELLS, accuracy_warnings, beam_cells_across,
                               contact_cells_across, surface_cell_size)
from gfem_sim.scene.scene import load_scene

README = Path(__file__).resolve().parents[1] / "README.md"

BOX = """
name: pad
mesh: {type: box, size: [0.1, 0.1, 0.05], origin: [-0.05, -0.05, -0.05], split: SPLIT}
material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.45, density: 1000}
fixed: [{slab: {axis: z, end: min, thickness: 1.0e-6}}]
resolution: 1600
"""
BEAM = """
name: beam
mesh: {type: beam, length: 1.0, width: 0.1, height: 0.1, split: SPLIT}
material: {model: corotated, youngs_modulus: 1.0e8, poisson_ratio: 0.3, density: 1000}
fixed: [{slab: {axis: x, end: min, thickness: 1.0e-6}}]
gravity: [0, 0, -9.81]
metrics: [tip_deflection]
"""


def _scene(tmp_path, text, split, resolution=None):
    path = tmp_path / "scene.yaml"
    path.write_text(text.replace("SPLIT", split))
    return load_scene(path, resolution=resolution)


@pytest.mark.parametrize("split", ["kuhn", "five"])
def test_surface_cells_of_a_lattice_are_its_spacing(split):
    mesh = gm.box(size=(0.1, 0.1, 0.05), cells=(10, 10, 5), origin=(-0.05, -0.05, -0.05), split=split)
    for point in ([0.0, 0.0, 0.0], [0.013, -0.021, 0.0], [0.05, 0.05, 0.0]):  # a node, inside a square, a corner
        assert surface_cell_size(mesh, point) == pytest.approx(0.01, rel=1e-12)
    assert contact_cells_across(mesh, [0, 0, 0], 0.01, 0.0009) == pytest.approx(2 * np.sqrt(0.01 * 0.0009) / 0.01)
    assert beam_cells_across(mesh) == 5


@pytest.mark.parametrize("split", ["kuhn", "five"])
def test_contact_warning_below_the_cells_limit(tmp_path, split):
    scene = _scene(tmp_path, BOX, split)  # 1600 tets: cells of about 6 mm
    h = surface_cell_size(scene.mesh, [0, 0, 0])
    radius = 0.01
    shallow = (MIN_CONTACT_CELLS * h / 2) ** 2 / radius * 0.9  # a patch 0.95 * 3 cells across
    deep = (MIN_CONTACT_CELLS * h / 2) ** 2 / radius * 1.1
    (warning,) = accuracy_warnings(scene, [0, 0, 0], radius, shallow)
    assert "contact patch" in warning and "--resolution" in warning
    assert accuracy_warnings(scene, [0, 0, 0], radius, deep) == []
    assert accuracy_warnings(scene) == []  # no tool, nothing to resolve


@pytest.mark.parametrize("split", ["kuhn", "five"])
def test_bending_warning_below_the_cells_limit(tmp_path, split):
    limit = MIN_BENDING_CELLS[split]
    per_cell = gm.SPLITS[split]
    coarse = _scene(tmp_path, BEAM, split, resolution=per_cell * 10 * (limit - 1) ** 3)
    fine = _scene(tmp_path, BEAM, split, resolution=per_cell * 10 * limit ** 3)
    assert beam_cells_across(coarse.mesh) == limit - 1 and beam_cells_across(fine.mesh) == limit
    (warning,) = accuracy_warnings(coarse)
    assert "bending" in warning and f"{split} split" in warning
    assert accuracy_warnings(fine) == []


def _readme_example(start: str) -> list[str]:
    """The arguments of the README's example command line that starts with `start`."""
    for line in README.read_text().splitlines():
        if line.startswith(start):
            return shlex.split(line.split("#")[0])[1:]
    raise AssertionError(f"README has no example starting {start!r}")


@pytest.mark.parametrize("start, error, bound", [
    # The targets: the cantilever within 5 % of beam theory (measured -3.6 %), the sphere
    # within 10 % of Hertz (measured +7.2 %; a 10 cm block on a table is not quite a half-space).
    ("gfem run cantilever --static", "tip_deflection_error", 0.05),
    ("gfem run block --tool sphere", "force_error", 0.10),
])
def test_readme_accuracy_examples_hold(start, error, bound):
    args = _readme_example(start)
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", *args, "--device", "cpu"], capture_output=True, text=True,
                         timeout=1200)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["static_converged"] and result["warnings"] == [], result
    assert abs(result[error]) < bound, f"{' '.join(args)}: {error} {100 * result[error]:+.1f} %"
