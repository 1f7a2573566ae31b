"""Finite-difference checks of the element energy, force and Hessian of every material."""

import numpy as np
import pytest
import warp as wp

from gfem_sim.fem import elasticity
from gfem_sim.fem.edge_energy import edge_stiffness_matrices, mat66d, vec6d
from gfem_sim.fem.material import MATERIAL_MODELS, lame_parameters, Material

MODELS = list(MATERIAL_MODELS)


def _tet(rng):
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64) * 0.1
    rest = rest + 0.02 * rng.standard_normal((4, 3))
    return rest


def _evaluate(model, rest, x, project=False, w=None, damaged=None):
    """Energy [J], gradient (4,3) [N] and Hessian (12,12) [N/m] of one tet, on the cpu device.

    damaged: None (no fracture data) or 6 flags in TET_EDGE_PAIRS order.
    """
    mat = Material(model=model, youngs_modulus=1.0e5, poisson_ratio=0.4)
    mu, lam = mat.kernel_parameters()
    inv_len2, edge_C = edge_stiffness_matrices(rest, np.array([[0, 1, 2, 3]]), *lame_parameters(1.0e5, 0.4))
    dm = np.stack([rest[1] - rest[0], rest[2] - rest[0], rest[3] - rest[0]], axis=1)
    vol = np.linalg.det(dm) / 6.0
    dev = "cpu"
    energy = wp.zeros(1, dtype=wp.float64, device=dev)
    f = wp.zeros(4, dtype=wp.vec3d, device=dev)
    kw = wp.zeros(4, dtype=wp.vec3d, device=dev)
    blocks = wp.zeros(16, dtype=wp.mat33d, device=dev)
    w = np.zeros((4, 3)) if w is None else w
    wp.launch(
        elasticity.evaluate_elements,
        dim=1,
        inputs=[
            wp.array(x, dtype=wp.vec3d, device=dev),
            wp.array(w, dtype=wp.vec3d, device=dev),
            wp.array([[0, 1, 2, 3]], dtype=wp.vec4i, device=dev),
            wp.array([np.linalg.inv(dm)], dtype=wp.mat33d, device=dev),
            wp.array([vol], dtype=wp.float64, device=dev),
            wp.array([mu], dtype=wp.float64, device=dev),
            wp.array([lam], dtype=wp.float64, device=dev),
            mat.model_id,
            int(project),
            1.0,
            wp.array(np.arange(16, dtype=np.int32).reshape(1, 16), dtype=wp.int32, device=dev),
            wp.zeros(4, dtype=wp.int32, device=dev),
            wp.array(np.arange(6, dtype=np.int32).reshape(1, 6), dtype=wp.int32, device=dev),
            wp.array(np.zeros(0 if damaged is None else 6) if damaged is None else np.asarray(damaged, np.int32), dtype=wp.int32, device=dev),
            wp.array(inv_len2, dtype=vec6d, device=dev),
            wp.array(edge_C, dtype=mat66d, device=dev),
        ],
        outputs=[energy, f, kw, blocks],
        device=dev,
    )
    K = blocks.numpy().reshape(4, 4, 3, 3).transpose(0, 2, 1, 3).reshape(12, 12)
    return energy.numpy()[0], f.numpy(), K, kw.numpy()


def _deformed(rest, rng, scale):
    F = np.eye(3) + scale * rng.standard_normal((3, 3))
    return rest @ F.T + 0.01 * rng.standard_normal(3)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("scale", [0.05, 0.4])
def test_force_is_energy_gradient(model, scale):
    rng = np.random.default_rng(1)
    rest = _tet(rng)
    x = _deformed(rest, rng, scale)
    _, f, _, _ = _evaluate(model, rest, x)
    h = 1e-7
    fd = np.zeros((4, 3))
    for a in range(4):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[a, k] += h
            xm[a, k] -= h
            fd[a, k] = (_evaluate(model, rest, xp)[0] - _evaluate(model, rest, xm)[0]) / (2 * h)
    # Central differences in float64: error ~ h^2 |E'''| + eps |E| / h, far below 1e-6 relative.
    assert np.abs(f - fd).max() <= 1e-6 * np.abs(f).max()


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("scale", [0.05, 0.4])
def test_hessian_is_force_jacobian(model, scale):
    rng = np.random.default_rng(2)
    rest = _tet(rng)
    x = _deformed(rest, rng, scale)
    _, _, K, _ = _evaluate(model, rest, x)
    h = 1e-7
    fd = np.zeros((12, 12))
    for a in range(4):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[a, k] += h
            xm[a, k] -= h
            fd[:, 3 * a + k] = ((_evaluate(model, rest, xp)[1] - _evaluate(model, rest, xm)[1]) / (2 * h)).ravel()
    assert np.abs(K - K.T).max() <= 1e-9 * np.abs(K).max()
    assert np.abs(K - fd).max() <= 1e-6 * np.abs(K).max()


@pytest.mark.parametrize("model", MODELS)
def test_kw_is_stiffness_times_w(model):
    rng = np.random.default_rng(3)
    rest = _tet(rng)
    x = _deformed(rest, rng, 0.2)
    w = rng.standard_normal((4, 3))
    _, _, K, kw = _evaluate(model, rest, x, w=w)
    assert np.allclose(kw.ravel(), K @ w.ravel(), rtol=1e-12, atol=1e-9 * np.abs(K).max())


@pytest.mark.parametrize("model", MODELS)
def test_rest_state_is_stress_free_and_rigid_motion_costs_nothing(model):
    rng = np.random.default_rng(4)
    rest = _tet(rng)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    x = rest @ q.T + np.array([0.3, -0.2, 0.1])
    energy, f, K, _ = _evaluate(model, rest, x)
    _, _, K0, _ = _evaluate(model, rest, rest)
    assert abs(energy) < 1e-12 and np.abs(f).max() < 1e-9
    # Six rigid modes in the null space of the rest stiffness, the other six positive.
    eig = np.linalg.eigvalsh(K0)
    assert np.all(np.abs(eig[:6]) < 1e-8 * eig[-1]) and eig[6] > 1e-3 * eig[-1]


@pytest.mark.parametrize("model", MODELS)
def test_projected_hessian_is_psd_and_exact_when_already_psd(model):
    rng = np.random.default_rng(5)
    rest = _tet(rng)
    # Strong compression and an inversion: exact Hessians go indefinite here.
    for F in (np.diag([0.5, 0.6, 0.4]), np.diag([1.0, 1.0, -0.3]), np.eye(3) + 0.6 * rng.standard_normal((3, 3))):
        x = rest @ F.T
        _, _, K, _ = _evaluate(model, rest, x, project=False)
        _, _, Kp, _ = _evaluate(model, rest, x, project=True)
        scale = np.abs(K).max()
        assert np.linalg.eigvalsh(Kp).min() >= -1e-9 * scale
        if np.linalg.eigvalsh(K).min() >= -1e-9 * scale:
            assert np.allclose(K, Kp, atol=1e-8 * scale)
    # Near rest the exact Hessian is PSD, so projection must not change it.
    x = _deformed(rest, rng, 0.01)
    _, _, K, _ = _evaluate(model, rest, x)
    _, _, Kp, _ = _evaluate(model, rest, x, project=True)
    assert np.allclose(K, Kp, atol=1e-8 * np.abs(K).max())


def test_linearisation_matches_linear_elasticity():
    """At rest every model has the stiffness of linear elasticity with the same E and nu."""
    rng = np.random.default_rng(6)
    rest = _tet(rng)
    stiffness = [_evaluate(m, rest, rest)[2] for m in MODELS]
    for K in stiffness[1:]:
        assert np.allclose(K, stiffness[0], rtol=1e-10, atol=1e-8 * np.abs(K).max())


# -- zeta: the damaged-tet energy (edge_energy) --------------------------------------------------

SUBSETS = [[(k >> b) & 1 for b in range(6)] for k in range(64)]


def _fd_gradient(fn, x, h=1e-7):
    g = np.zeros_like(x)
    for a in range(4):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[a, k] += h
            xm[a, k] -= h
            g[a, k] = (fn(xp) - fn(xm)) / (2 * h)
    return g


def test_edge_stiffness_is_stvk_written_in_edge_strains():
    """1/2 eps^T C eps over the six Green edge strains equals the StVK element energy; C is SPD."""
    rng = np.random.default_rng(7)
    rest = _tet(rng)
    x = _deformed(rest, rng, 0.3)
    stvk_energy = _evaluate("stvk", rest, x)[0]
    inv_len2, C = edge_stiffness_matrices(rest, np.array([[0, 1, 2, 3]]), *lame_parameters(1.0e5, 0.4))
    pairs = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    eps = 0.5 * (np.einsum("ei,ei->e", d, d) * inv_len2[0] - 1.0)
    volume = np.linalg.det(np.stack([rest[1] - rest[0], rest[2] - rest[0], rest[3] - rest[0]], axis=1)) / 6.0
    assert np.isclose(0.5 * volume * eps @ C[0] @ eps, stvk_energy, rtol=1e-12)
    assert np.linalg.eigvalsh(C[0]).min() > 0.0


@pytest.mark.parametrize("subset", SUBSETS[1:], ids=[f"mask{k}" for k in range(1, 64)])
def test_damaged_energy_force_and_hessian_are_consistent(subset):
    rng = np.random.default_rng(sum(b << i for i, b in enumerate(subset)))
    rest = _tet(rng)
    x = _deformed(rest, rng, 0.25)
    energy, f, K, _ = _evaluate("neohookean", rest, x, damaged=subset)
    fd_force = _fd_gradient(lambda y: _evaluate("neohookean", rest, y, damaged=subset)[0], x)
    scale = max(np.abs(f).max(), 1e-30)
    assert np.abs(f - fd_force).max() <= 1e-6 * scale + 1e-12
    h = 1e-7
    fd_K = np.zeros((12, 12))
    for a in range(4):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[a, k] += h
            xm[a, k] -= h
            fd_K[:, 3 * a + k] = ((_evaluate("neohookean", rest, xp, damaged=subset)[1] - _evaluate("neohookean", rest, xm, damaged=subset)[1]) / (2 * h)).ravel()
    kscale = max(np.abs(K).max(), 1e-30)
    assert np.abs(K - K.T).max() <= 1e-10 * kscale
    assert np.abs(K - fd_K).max() <= 1e-6 * kscale + 1e-9
    # Projected: symmetric positive semi-definite whatever the deformation.
    for F in (np.diag([0.6, 0.7, 0.5]), np.eye(3) + 0.5 * rng.standard_normal((3, 3))):
        _, _, Kp, _ = _evaluate("neohookean", rest, rest @ F.T, project=True, damaged=subset)
        assert np.linalg.eigvalsh(Kp).min() >= -1e-9 * max(np.abs(Kp).max(), 1e-30)


def test_fully_damaged_tet_has_no_energy_and_frees_its_nodes():
    rng = np.random.default_rng(9)
    rest = _tet(rng)
    x = _deformed(rest, rng, 0.5)
    energy, f, K, _ = _evaluate("corotated", rest, x, damaged=[1] * 6)
    assert energy == 0.0 and np.abs(f).max() == 0.0 and np.abs(K).max() == 0.0
    # Edges 0-1, 0-2, 0-3 broken: vertex 0 feels nothing, the other three stay bound.
    energy, f, K, _ = _evaluate("corotated", rest, x, damaged=[1, 1, 1, 0, 0, 0])
    assert np.abs(f[0]).max() == 0.0 and np.abs(K[:3]).max() == 0.0 and energy > 0.0
