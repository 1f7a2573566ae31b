"""The bench commands' outputs (`gfem bench step`, `tradeoff` and `onestep`): stdout is exactly
the JSON with --json, and --out / --markdown / --csv / --png are written. Tiny meshes: what is
checked here is the plumbing, and that a row carries what docs/benchmarks.md reports."""

import json
import subprocess
import sys

import pytest


def _gfem(*args, timeout=600):
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", *args], capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return out


def test_bench_step_writes_json_and_markdown(tmp_path):
    out = _gfem("bench", "step", "--device", "cpu", "--resolutions", "1500", "--grids", "50/all", "--steps", "3",
                "--warmup", "1", "--json", "--out", str(tmp_path / "s.json"), "--markdown", str(tmp_path / "s.md"))
    rows = json.loads(out.stdout)  # nothing but the JSON on stdout (Warp's messages go to stderr)
    assert rows == json.loads((tmp_path / "s.json").read_text())
    (row,) = rows
    assert row["grid"] == "50/all" and row["steps"] == 3 and row["finite"]
    assert row["step_ms_median"] > 0 and row["steps_per_s"] == pytest.approx(1e3 / row["step_ms_median"])
    # one step of one V-cycle against Newton to convergence: wrong, but not by more than the step itself
    assert row["reference"] == "newton+direct" and 0 < row["step_error_vs_converged"] < 1.5
    assert "50/all" in (tmp_path / "s.md").read_text()


def test_bench_tradeoff_writes_every_output_and_redraws_from_json(tmp_path):
    out = _gfem("bench", "tradeoff", "--scene", "hanging_sphere", "--resolution", "1500", "--steps", "3", "--device", "cpu",
                "--configs", "mg,pcg10", "--json", "--out", str(tmp_path / "t.json"), "--csv", str(tmp_path / "t.csv"))
    rows = json.loads(out.stdout)
    assert [r["config"] for r in rows] == ["direct", "mg", "pcg10"]
    assert rows[0]["traj_error_max"] == 0 and rows[1]["traj_error_max"] > 0
    assert (tmp_path / "t.csv").read_text().count("\n") == 4  # header + 3 rows
    _gfem("bench", "tradeoff", "--from-json", str(tmp_path / "t.json"), "--png", str(tmp_path / "t.png"),
          "--markdown", str(tmp_path / "t.md"))
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "reference (Newton + direct)" in (tmp_path / "t.md").read_text()


def test_bench_onestep_reports_one_step_errors_and_iterations(tmp_path):
    out = _gfem("bench", "onestep", "--scenes", "hanging_sphere", "--resolution", "1500", "--steps", "2", "--device", "cpu",
                "--configs", "mg,mg_pcg6", "--json", "--markdown", str(tmp_path / "o.md"))
    paper, pcg = json.loads(out.stdout)
    assert (paper["config"], pcg["config"]) == ("mg", "mg_pcg6")
    assert paper["linear_iterations"] is None and pcg["linear_iterations"] > 0
    # the paper's one cycle against CG to 1e-6 (2.3e-2 and 2.4e-3 measured at 1,920 tets)
    assert 0 < pcg["one_step_error"] < paper["one_step_error"]
    assert "MG-PCG to 1e-6" in (tmp_path / "o.md").read_text()


def test_a_bad_configuration_is_refused_by_name():
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", "bench", "tradeoff", "--configs", "mg,nope", "--device", "cpu"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "nope" in out.stderr and "Traceback" not in out.stderr


def test_bench_interactive_times_every_step_and_marks_the_cuts(tmp_path):
    """The cut scenario on a 1k block: the two cut lines change the topology (each once), the
    timeline has one row per step after the warm-up, and the summary is computed from it."""
    # --no-reference: the converged comparison run (tests/test_default_solver.py checks it) would
    # take minutes here.
    out = _gfem("bench", "interactive", "--scenarios", "cut", "--resolution", "1000", "--device", "cpu", "--json", "--no-reference",
                "--out", str(tmp_path / "i.json"), "--png", str(tmp_path / "i.png"), "--markdown", str(tmp_path / "i.md"))
    (row,) = json.loads(out.stdout)
    assert [row] == json.loads((tmp_path / "i.json").read_text())
    steps = [s["step_ms"] for s in row["timeline"]]
    assert row["steps"] == len(steps) == 100  # 2 s at the node's 50 Hz
    assert row["step_ms_median"] == pytest.approx(sorted(steps)[49] / 2 + sorted(steps)[50] / 2)
    assert row["step_ms_max"] == max(steps) and row["steps_over_2x_median"] == sum(s > 2 * row["step_ms_median"] for s in steps)
    assert row["topology_changes"] == 2 and row["damaged_edges_end"] > 0
    assert (tmp_path / "i.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "cut" in (tmp_path / "i.md").read_text()
