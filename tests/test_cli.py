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


def test_errors_are_one_clear_line():
    out = _gfem("run", "no_such_scene")
    assert out.returncode == 2
    assert "unknown scene 'no_such_scene'" in out.stderr and "Traceback" not in out.stderr
    out = _gfem("run", "cantilever", "--grid", "50", "--steps", "1")
    assert out.returncode == 2 and "grid" in out.stderr and "Traceback" not in out.stderr
