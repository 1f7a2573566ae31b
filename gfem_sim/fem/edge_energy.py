"""zeta (paper eq. 2): the energy of a tet with damaged edges, as a quadratic form in edge strains.

Graph-based FEM (Khodabakhshi et al. 2016; Mandal et al. 2023) sees a tet as six edges. The Green
strain E (6 independent components) and the six edge strains

    eps_e = (|x_b - x_a|^2 - L_e^2) / (2 L_e^2) = n_e^T E n_e        (n_e: rest unit direction)

determine each other linearly (eps = T e, T invertible for a non-degenerate tet), so the StVK
energy density mu tr(E^2) + lam/2 tr(E)^2 = 1/2 e^T C_v e is exactly the quadratic form

    psi(eps) = 1/2 eps^T C eps,     C = T^-T C_v T^-1    (6x6, symmetric positive definite).

Damage removes an edge from the element: its row and column of C are zeroed,

    zeta(psi) = psi*(eps) = 1/2 eps^T C* eps,   C* = D C D,  D = diag(1 - damaged_e).

This is a real energy: f_int* = dpsi*/dx and K* = d2psi*/dx2 follow by the chain rule through
eps(x) (eq. 6-7), so they are consistent by construction (finite-difference tested for all 64
damage subsets). C* is positive semi-definite, so the Gauss-Newton part J^T C* J of K* is PSD; the
remaining part sum_e s_e d2eps_e/dx2 (s = C* eps, d2eps_e/dx2 = +-I / L_e^2 on the edge's nodes)
is PSD where s_e >= 0 and is clamped there when the Hessian is projected, so K* stays symmetric
positive semi-definite. A node whose edges are all damaged appears in no eps_e of C*: it moves
freely, with its mass only. With no damage psi* is the StVK energy exactly (tested); tets without
damage keep their own material model, tets with damage switch to psi*.
"""

import numpy as np
import warp as wp

__all__ = ["mat66d", "vec6d", "edge_energy", "edge_second_piola", "edge_stiffness_matrices"]

mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)
vec6d = wp.types.vector(6, wp.float64)

# Local vertex pairs of the six tet edges (the order of mesh.TET_EDGE_PAIRS).
_vec6i = wp.types.vector(6, wp.int32)
_EDGE_A = wp.constant(_vec6i(0, 0, 0, 1, 1, 2))
_EDGE_B = wp.constant(_vec6i(1, 2, 3, 2, 3, 3))
_TET_EDGE_PAIRS = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def edge_stiffness_matrices(vertices: np.ndarray, tets: np.ndarray, mu: float, lam: float):
    """Per tet: 1 / L_e^2 (m, 6) [1/m^2] and C = T^-T C_v T^-1 (m, 6, 6) [Pa] with linear Lame mu, lam."""
    d = vertices[tets[:, _TET_EDGE_PAIRS[:, 1]]] - vertices[tets[:, _TET_EDGE_PAIRS[:, 0]]]  # (m, 6, 3)
    len2 = np.einsum("mei,mei->me", d, d)
    n = d / np.sqrt(len2)[..., None]
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    # eps_e = T e with e = (E11, E22, E33, E23, E13, E12)
    T = np.stack([x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y], axis=-1)  # (m, 6, 6)
    Cv = np.zeros((6, 6))
    Cv[:3, :3] = lam
    Cv[:3, :3] += 2.0 * mu * np.eye(3)
    Cv[3:, 3:] = 4.0 * mu * np.eye(3)
    Tinv = np.linalg.inv(T)
    C = np.einsum("mji,jk,mkl->mil", Tinv, Cv, Tinv)
    return 1.0 / len2, 0.5 * (C + np.transpose(C, (0, 2, 1)))


@wp.func
def edge_energy(
    x0: wp.vec3d,
    x1: wp.vec3d,
    x2: wp.vec3d,
    x3: wp.vec3d,
    inv_len2: vec6d,
    C: mat66d,
    intact: vec6d,
    V0: wp.float64,
    project: int,
):
    """psi* of one tet: (energy [J], forces dE/dx_a as rows of a 4x3 matrix [N], the 16 stiffness
    blocks K_pq packed as rows 12p + 3q .. 12p + 3q + 2 of a 48x3 matrix [N/m], and s = C* eps,
    the stress conjugate to each edge strain [Pa])."""
    xs = wp.matrix_from_rows(x0, x1, x2, x3)  # 4x3
    eps = vec6d()
    d = wp.matrix(shape=(6, 3), dtype=wp.float64)
    for e in range(6):
        de = xs[_EDGE_B[e]] - xs[_EDGE_A[e]]
        d[e] = de
        eps[e] = wp.float64(0.5) * (wp.dot(de, de) * inv_len2[e] - wp.float64(1.0))
    # C* = D C D
    Cs = mat66d()
    for e in range(6):
        for f in range(6):
            Cs[e, f] = intact[e] * C[e, f] * intact[f]
    s = Cs * eps
    energy = wp.float64(0.5) * V0 * wp.dot(eps, s)

    # J: d eps_e / d x_b = g_e, d eps_e / d x_a = -g_e with g_e = d_e / L_e^2 (edge e = (a, b)).
    g = wp.matrix(shape=(6, 3), dtype=wp.float64)
    forces = wp.matrix(shape=(4, 3), dtype=wp.float64)
    blocks = wp.matrix(shape=(48, 3), dtype=wp.float64)  # block (p, q) is rows 12p + 3q .. +2
    for e in range(6):
        g[e] = inv_len2[e] * d[e]
        fe = (V0 * s[e]) * g[e]
        forces[_EDGE_B[e]] = forces[_EDGE_B[e]] + fe
        forces[_EDGE_A[e]] = forces[_EDGE_A[e]] - fe
    # Gauss-Newton part J^T C* J: pair (e, f) adds +-C*_ef g_e g_f^T to the blocks (p, q) of
    # their end nodes: + for (b_e, b_f) and (a_e, a_f), - for the mixed ones. One flat loop of 36,
    # which Warp keeps as a loop instead of unrolling it (compact code, quick to compile).
    for ef in range(36):
        e = ef // 6
        f = ef % 6
        c = V0 * Cs[e, f]
        if c != wp.float64(0.0):
            T = c * wp.outer(g[e], g[f])
            for k in range(4):
                p = wp.where(k < 2, _EDGE_B[e], _EDGE_A[e])
                q = wp.where(k % 2 == 0, _EDGE_B[f], _EDGE_A[f])
                sign = wp.where(k == 0 or k == 3, wp.float64(1.0), wp.float64(-1.0))
                r0 = 12 * p + 3 * q
                blocks[r0] = blocks[r0] + sign * T[0]
                blocks[r0 + 1] = blocks[r0 + 1] + sign * T[1]
                blocks[r0 + 2] = blocks[r0 + 2] + sign * T[2]
    # Geometric part s_e d2eps_e/dx2 = s_e / L_e^2 [[I, -I], [-I, I]] on (a_e, b_e); clamped to
    # s_e >= 0 when projecting (where an edge is compressed this term is negative definite).
    for e in range(6):
        se = s[e]
        if project != 0:
            se = wp.max(se, wp.float64(0.0))
        k_geo = V0 * se * inv_len2[e]
        a = _EDGE_A[e]
        b = _EDGE_B[e]
        for r in range(3):
            blocks[12 * a + 3 * a + r, r] = blocks[12 * a + 3 * a + r, r] + k_geo
            blocks[12 * b + 3 * b + r, r] = blocks[12 * b + 3 * b + r, r] + k_geo
            blocks[12 * a + 3 * b + r, r] = blocks[12 * a + 3 * b + r, r] - k_geo
            blocks[12 * b + 3 * a + r, r] = blocks[12 * b + 3 * a + r, r] - k_geo
    return energy, forces, blocks, s


@wp.func
def edge_second_piola(s: vec6d, dm_inv: wp.mat33d):
    """S* = dpsi*/dE = sum_e s_e n_e n_e^T [Pa], n_e the rest unit edge directions (from Dm)."""
    Dm = wp.inverse(dm_inv)
    X = wp.matrix_from_rows(wp.vec3d(), Dm[:, 0], Dm[:, 1], Dm[:, 2])  # rest corners, x0 at origin
    S = wp.mat33d()
    for e in range(6):
        de = X[_EDGE_B[e]] - X[_EDGE_A[e]]
        S = S + (s[e] / wp.dot(de, de)) * wp.outer(de, de)
    return S
