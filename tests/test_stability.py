"""The stability map (`gfem bench stability`): the default configuration must keep passing every
stress case the committed map (docs/results/stability_cpu.json) shows it passing, and each
failure criterion must be able to fail."""

import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from gfem_app.bench import stability
from gfem_sim.scene.solver_options import solver_from_config

MAP = Path(__file__).resolve().parent.parent / "docs" / "results" / "stability_cpu.json"


def _committed() -> list[dict]:
    return json.loads(MAP.read_text())


@pytest.fixture(scope="module")
def setups(device):
    return {name: stability.build_case(case, device) for name, case in stability.CASES.items()}


def test_the_committed_map_covers_every_case_and_method():
    """The map is regenerated when a case or method is added (a case missing from it would
    leave the default unchecked there)."""
    rows = _committed()
    assert {(r["method"], r["case"]) for r in rows} == {(m, c) for m in stability.METHODS for c in stability.CASES}
    assert all(r["tet_count"] == stability.base_mesh().tet_count for r in rows)


def test_the_default_passes_every_case_the_map_shows_it_passing(setups):
    """Runs the default configuration (multigrid, the accurate preset, 50/all) over all the
    stress cases and compares with the committed map."""
    passing = {r["case"] for r in _committed() if r["method"] == stability.DEFAULT_METHOD and r["passed"]}
    assert passing, "the committed map shows the default passing nothing"
    regressions = []
    for name in stability.CASES:
        if name in passing:
            row = stability.run_case(setups[name], stability.DEFAULT_METHOD)
            if not row["passed"]:
                regressions.append((name, stability.cell_text(row)[1]))
    assert not regressions, f"the default configuration now fails: {regressions}"


def test_the_default_passes_every_case_the_papers_cycle_passes_and_keeps_free_motion():
    """Issue 16: switching the default from the paper's cycle lost no case, and the free-falling
    stiff body, which the paper's cycle stops, falls."""
    rows = _committed()
    passed = {m: {r["case"] for r in rows if r["method"] == m and r["passed"]} for m in ("multigrid", stability.DEFAULT_METHOD)}
    assert passed["multigrid"] <= passed[stability.DEFAULT_METHOD]
    assert "free_stiff" in passed[stability.DEFAULT_METHOD] and "free_stiff" not in passed["multigrid"]


def test_explicit_at_large_dt_is_reported_as_a_failure(setups):
    """dt = 1/30 s is 17 times the explicit CFL limit of the base block: it must blow up, and
    the map must say so (measured: energy x6e4 at step 2)."""
    row = stability.run_case(setups["large_dt"], "explicit")
    assert not row["passed"] and row["failure"] in ("energy", "speed", "non-finite")
    assert row["failed_step"] <= 5
    assert stability.cell_text(row)[0] == "FAIL"


def test_inverted_elements_that_stay_inverted_fail(setups):
    """The inversion criterion: the inverted case stepped zero times still has its 24 inverted
    tets at the end."""
    row = stability.run_case(setups["inverted"], stability.DEFAULT_METHOD, steps=0)
    assert row["inverted_start"] == row["inverted_end"] > 0
    assert not row["passed"] and row["failure"] == "inverted"


class _Pump:
    """A solver that injects energy without blowing up fast: the default step, then every
    velocity scaled by 1.5 (kinetic energy x2.25 per step)."""

    def __init__(self, model):
        self.inner = solver_from_config(stability.METHODS[stability.DEFAULT_METHOD], model)
        self.name = "pump"

    def step(self, a, b, control, dt):
        self.inner.step(a, b, control, dt)
        b.velocities.assign(1.5 * b.velocities.numpy())


def test_energy_created_from_nothing_fails_before_anything_overflows(setups):
    """The energy criterion catches a run that gains energy while it is still finite and slow
    (below the 50 m/s speed limit): the pump above on the baseline case."""
    setup = setups["baseline"]
    row = stability.run_case(setup, _Pump(setup.model))
    assert not row["passed"] and row["failure"] == "energy", row
    assert row["max_speed_m_s"] < stability.MAX_SPEED


def test_inverted_tets_counts_only_intact_tets():
    mesh = stability.base_mesh()
    x = mesh.vertices.copy()
    x[:, 2] *= -1.0  # a mirror image: every tet inverted
    damage = np.zeros(mesh.edges.shape[0], np.int32)
    assert stability.inverted_tets(mesh, x, damage)[0] == mesh.tet_count
    damage[mesh.tet_edges[:10, 0]] = 1  # these tets (and their neighbours on those edges) broken
    intact = ~damage[mesh.tet_edges].any(axis=1)
    count, min_det = stability.inverted_tets(mesh, x, damage)
    assert count == intact.sum() < mesh.tet_count and min_det == pytest.approx(-1.0)


def test_the_command_line_writes_json_csv_and_png(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "gfem_app.cli", "bench", "stability", "--device", "cpu", "--methods", "explicit",
         "--cases", "stiff", "--json", "--csv", str(tmp_path / "m.csv"), "--png", str(tmp_path / "m.png"),
         "--markdown", str(tmp_path / "m.md")],
        capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)  # stdout is exactly the JSON
    assert [(r["method"], r["case"], r["passed"]) for r in rows] == [("explicit", "stiff", False)]
    assert (tmp_path / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "explicit" in (tmp_path / "m.csv").read_text() and "**FAIL**" in (tmp_path / "m.md").read_text()


class _Brake:
    """A solver that holds motion back without any instability: the converged step, then every
    velocity scaled by 0.9 (a free body falls short of the free fall)."""

    def __init__(self, model):
        self.inner = solver_from_config(stability.METHODS["direct"], model)
        self.name = "brake"

    def step(self, a, b, control, dt):
        self.inner.step(a, b, control, dt)
        b.velocities.assign(0.9 * b.velocities.numpy())


def test_a_free_piece_held_back_fails_and_the_converged_solve_falls_freely(setups):
    """The free-fall criterion: the converged solve falls (n + 1) / n g t^2 / 2 (to 1e-6) in both
    free cases and passes; the brake above, stable in every other sense, fails on the fragment."""
    for name in ("fragment", "free_stiff"):
        row = stability.run_case(setups[name], "direct")
        assert row["passed"], row
        assert row["fragment_drop_ratio"] == pytest.approx(row["free_fall_ratio"], rel=1e-6)
    setup = setups["fragment"]
    row = stability.run_case(setup, _Brake(setup.model))
    assert not row["passed"] and row["failure"] == "free_fall", row
    assert row["max_speed_m_s"] < stability.MAX_SPEED and row["energy_ratio"] < 0.0
    assert stability.cell_text(row) == ("FAIL", f"drop {row['fragment_drop_ratio']:.3f} of {row['free_fall_ratio']:.3f} x g t^2/2")
