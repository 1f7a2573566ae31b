"""The `gfem` command line, run as a user runs it (a subprocess of the installed entry point)."""

import json
import subprocess
import sys

import pytest


def _gfem(*args):
    return subprocess.run([sys.executable, "-m", "gfem_app.cli", *args], capture_output=True, text=True, timeout=600)


def test_run_json_reports_the_required_fields():
    out = _gfem("run", "hanging_sphere", "--steps", "3", "--device", "cpu", "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)  # stdout is exactly one JSON object
    for key in ("scene", "device", "node_count", "tet_count", "steps", "step_ms_median", "volume_change"):
        assert key in result
    assert result["scene"] == "hanging_sphere" and result["steps"] == 3 and result["device"] == "cpu"
    assert result["finite"] and abs(result["volume_change"]) < 0.05


def test_static_cantilever_reports_euler_bernoulli():
    out = _gfem("run", "cantilever", "--static", "--json", "--device", "cpu")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["static_converged"]
    assert result["analytic_tip_deflection_m"] == pytest.approx(0.014715, rel=1e-4)
    assert 0.8 < result["tip_deflection_m"] / result["analytic_tip_deflection_m"] < 1.0
    assert result["tip_deflection_error"] == pytest.approx(result["tip_deflection_m"] / result["analytic_tip_deflection_m"] - 1)
    assert isinstance(result["warnings"], list)


def test_grid_and_solver_options():
    out = _gfem("run", "cantilever", "--steps", "2", "--grid", "20/100/all", "--preset", "vcycle", "--json", "--device", "cpu")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["grid"] == "20/100/all"


@pytest.mark.parametrize("outputs", [[], ["--export-tets", "t.vtu", "--export-surface", "s.obj", "--record", "r.mcap", "--csv", "c.csv"]])
def test_a_diverged_run_exits_3_with_its_json_whatever_it_writes(tmp_path, outputs):
    """Explicit integration at 80 times its stable step (0.005 s on a 200-tet cantilever) blows
    up within 60 steps. The run still prints its JSON (finite: false, non-finite numbers as
    null) and exits 3; a NaN surface or tet mesh is not written (the tet export used to refuse
    it with "bad input", exit 2, no JSON)."""
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", "run", "cantilever", "--solver", "explicit", "--resolution", "200",
                          "--steps", "60", "--json", "--device", "cpu", *outputs], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 3, out.stderr
    result = json.loads(out.stdout)
    assert result["finite"] is False and result["tip_deflection_m"] is None
    if outputs:
        assert result["exports_skipped"] and not (tmp_path / "t.vtu").exists() and not (tmp_path / "s.obj").exists()
        assert (tmp_path / "c.csv").exists() and result["record"] == "r.mcap"


def test_no_steps_means_no_deflection():
    out = _gfem("run", "cantilever", "--steps", "0", "--resolution", "200", "--json", "--device", "cpu")
    assert out.returncode == 0, out.stderr
    assert '"tip_deflection_m": 0.0' in out.stdout  # not -0.0


def test_errors_are_one_clear_line():
    out = _gfem("run", "no_such_scene")
    assert out.returncode == 2
    assert "unknown scene 'no_such_scene'" in out.stderr and "Traceback" not in out.stderr
    out = _gfem("run", "cantilever", "--grid", "50", "--steps", "1")
    assert out.returncode == 2 and "grid" in out.stderr and "Traceback" not in out.stderr
