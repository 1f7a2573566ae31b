"""Cantilever under its own weight against Euler-Bernoulli, and convergence under refinement.

Reference: Euler-Bernoulli q L^4 / 8EI. Timoshenko's shear correction would add 1.0 % for this
beam (h/L = 0.1, nu = 0.3), but the face clamped in all components stiffens it back: an
independent quadratic-tet solve converges to within 0.1 % of Euler-Bernoulli
(docs/accuracy.md). Linear tets lock in bending, so coarse meshes come out too stiff; the scene's
five-tet split at its default 20k tets (7 cells across) measured -3.6 %, hence the 5 % bound.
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


def test_within_5_percent_of_euler_bernoulli(refinement):
    error, _, _ = refinement[-1]
    assert abs(error) < 0.05, f"tip deflection {100 * error:+.1f} % off Euler-Bernoulli"


def test_error_shrinks_under_refinement(refinement):
    errors = np.array([abs(e) for e, _, _ in refinement])
    h = np.array([c for _, c, _ in refinement])
    assert np.all(np.diff(errors) < 0), errors
    rate = np.polyfit(np.log(h), np.log(errors), 1)[0]
    # Linear tets converge at O(h^2) in displacement asymptotically; in this pre-asymptotic range
    # (bending locking still receding) the Kuhn split measured 1.3 to 1.6. Demand first order.
    assert rate > 1.0, f"fitted convergence rate {rate:.2f}"
