"""Cantilever under its own weight against Euler-Bernoulli, and convergence under refinement.

Tolerance: Euler-Bernoulli neglects shear; Timoshenko's correction for this beam
(h/L = 0.1, nu = 0.3) adds about 1 % of deflection, so the converged 3D answer sits slightly
above q L^4 / 8EI. Linear tetrahedra lock in bending, so coarse meshes are too stiff: the test
resolution (~20k tets) is the smallest at which the error is inside 10 %.
"""

import numpy as np
import pytest

from gfem_sim import Control, SolverDirect, State
from gfem_sim.metrics import scene_metrics
from gfem_sim.scene.scene import load_scene


def _static_error(device, resolution):
    scene = load_scene("cantilever", resolution=resolution)
    model = scene.build_model(device)
    state = State(model)
    info = SolverDirect(model).solve_static(state, Control(model))
    assert info["converged"]
    m = scene_metrics(scene, state.positions.numpy())
    lo, hi = scene.mesh.bounds
    cell = (hi[1] - lo[1]) / round((hi[1] - lo[1]) / np.min(np.diff(np.unique(scene.mesh.vertices[:, 1]))))
    return m["tip_deflection_m"] / m["analytic_tip_deflection_m"] - 1.0, cell, m


@pytest.fixture(scope="module")
def refinement(device):
    return [_static_error(device, r) for r in (2_000, 5_000, 20_000)]


def test_small_deflection(refinement):
    _, _, m = refinement[-1]
    assert m["tip_deflection_m"] / 1.0 < 0.02  # 1.5 % of the length: small deflection holds


def test_within_10_percent_of_euler_bernoulli(refinement):
    error, _, _ = refinement[-1]
    assert abs(error) < 0.10, f"tip deflection {100 * error:+.1f} % off Euler-Bernoulli"


def test_error_shrinks_under_refinement(refinement):
    errors = np.array([abs(e) for e, _, _ in refinement])
    h = np.array([c for _, c, _ in refinement])
    assert np.all(np.diff(errors) < 0), errors
    rate = np.polyfit(np.log(h), np.log(errors), 1)[0]
    # Linear tets converge at O(h^2) in displacement asymptotically; this pre-asymptotic range
    # (bending locking still receding) measured 1.3 to 1.6. Demand at least first order.
    assert rate > 1.0, f"fitted convergence rate {rate:.2f}"
