"""Element energy, internal force and stiffness of linear tetrahedra, as Warp functions.

Every material is written as an energy density of the principal stretches, Psi(s1, s2, s3), with
a rotation-variant SVD F = U diag(s) V^T (det U = det V = 1, the sign of an inversion carried by
s3). Then (Teran et al. 2005; Smith et al. 2019, "Analytic eigensystems for isotropic distortion
energies"):

    P = U diag(dPsi/ds) V^T
    dP/dF = sum over 9 modes  lambda_m vec(Q_m) vec(Q_m)^T,  Q_m = U Qhat_m V^T

with three "scaling" modes from the 3x3 Hessian H = d2Psi/ds2 (Qhat = diag of its eigenvectors),
and for each pair (i, j) a "flip" mode (E_ij + E_ji)/sqrt2 with lambda = (Psi_i - Psi_j)/(s_i - s_j)
and a "twist" mode (E_ij - E_ji)/sqrt2 with lambda = (Psi_i + Psi_j)/(s_i + s_j). Each material
gives these quotients in closed form, so nothing divides by a vanishing s_i - s_j. Projecting the
Hessian onto SPD (needed where Newton must descend: inversion, compression of StVK, ...) is just
clamping the 9 eigenvalues at zero; with projection off the Hessian is exact (finite-difference
tested).

With F = sum_a x_a g_a^T (g_a: gradients of the linear shape functions at rest) the element
stiffness block between nodes a and b is  K_ab = V0 U M_ab U^T, where M_ab is assembled in the
singular-vector frame from p_a = V^T g_a, p_b = V^T g_b (see `frame_block`).
"""

import warp as wp

from gfem_sim.fem.edge_energy import edge_energy, edge_second_piola, mat66d, vec6d

__all__ = [
    "MATERIAL_COROTATED",
    "MATERIAL_NEOHOOKEAN",
    "MATERIAL_STVK",
    "deformation_gradient",
    "element_gradients",
    "constrained_block",
    "element_stress",
    "evaluate_elements",
    "free_projection",
    "material_element",
    "psi_derivatives",
    "rotation_variant_svd",
]

MATERIAL_COROTATED = wp.constant(0)
MATERIAL_STVK = wp.constant(1)
MATERIAL_NEOHOOKEAN = wp.constant(2)

_SQRT_HALF = wp.constant(wp.float64(0.7071067811865476))


@wp.func
def rotation_variant_svd(F: wp.mat33d):
    """F = U diag(s) V^T with U, V proper rotations; an inversion shows as s[2] < 0."""
    U = wp.mat33d()
    s = wp.vec3d()
    V = wp.mat33d()
    wp.svd3(F, U, s, V)
    if wp.determinant(U) < wp.float64(0.0):
        U = wp.matrix_from_cols(U[:, 0], U[:, 1], -U[:, 2])
        s = wp.vec3d(s[0], s[1], -s[2])
    if wp.determinant(V) < wp.float64(0.0):
        V = wp.matrix_from_cols(V[:, 0], V[:, 1], -V[:, 2])
        s = wp.vec3d(s[0], s[1], -s[2])
    return U, s, V


@wp.func
def _safe_denominator(d: wp.float64):
    # Only the co-rotated twist quotient divides by s_i + s_j, which vanishes under extreme
    # inversion; keep its sign and bound it away from zero.
    eps = wp.float64(1.0e-8)
    if wp.abs(d) < eps:
        if d < wp.float64(0.0):
            return -eps
        return eps
    return d


@wp.func
def psi_derivatives(kind: int, mu: wp.float64, lam: wp.float64, s: wp.vec3d):
    """Energy density [J/m^3] and its principal-stretch derivatives.

    Returns (psi, dpsi, H, flip, twist): dpsi[i] = dPsi/ds_i, H = d2Psi/ds2, and the flip/twist
    eigenvalues for the pairs (0,1), (0,2), (1,2), in that order.
    """
    one = wp.float64(1.0)
    half = wp.float64(0.5)
    psi = wp.float64(0.0)
    dpsi = wp.vec3d()
    H = wp.mat33d()
    flip = wp.vec3d()
    twist = wp.vec3d()
    if kind == MATERIAL_COROTATED:
        # Psi = mu |F - R|^2 + lam/2 tr(S - I)^2
        d = s - wp.vec3d(one, one, one)
        tr = d[0] + d[1] + d[2]
        psi = mu * wp.dot(d, d) + half * lam * tr * tr
        dpsi = wp.float64(2.0) * mu * d + lam * tr * wp.vec3d(one, one, one)
        for i in range(3):
            for j in range(3):
                H[i, j] = lam
            H[i, i] = H[i, i] + wp.float64(2.0) * mu
        flip = wp.vec3d(wp.float64(2.0) * mu, wp.float64(2.0) * mu, wp.float64(2.0) * mu)
        twist = wp.vec3d(
            (dpsi[0] + dpsi[1]) / _safe_denominator(s[0] + s[1]),
            (dpsi[0] + dpsi[2]) / _safe_denominator(s[0] + s[2]),
            (dpsi[1] + dpsi[2]) / _safe_denominator(s[1] + s[2]),
        )
    elif kind == MATERIAL_STVK:
        # Psi = mu |E|^2 + lam/2 tr(E)^2,  E_i = (s_i^2 - 1) / 2
        e = half * wp.vec3d(s[0] * s[0] - one, s[1] * s[1] - one, s[2] * s[2] - one)
        tr = e[0] + e[1] + e[2]
        psi = mu * wp.dot(e, e) + half * lam * tr * tr
        for i in range(3):
            dpsi[i] = s[i] * (wp.float64(2.0) * mu * e[i] + lam * tr)
            for j in range(3):
                H[i, j] = lam * s[i] * s[j]
            H[i, i] = H[i, i] + wp.float64(2.0) * mu * e[i] + lam * tr + wp.float64(2.0) * mu * s[i] * s[i]
        flip = wp.vec3d(
            lam * tr + mu * (s[0] * s[0] + s[0] * s[1] + s[1] * s[1] - one),
            lam * tr + mu * (s[0] * s[0] + s[0] * s[2] + s[2] * s[2] - one),
            lam * tr + mu * (s[1] * s[1] + s[1] * s[2] + s[2] * s[2] - one),
        )
        twist = wp.vec3d(
            lam * tr + mu * (s[0] * s[0] - s[0] * s[1] + s[1] * s[1] - one),
            lam * tr + mu * (s[0] * s[0] - s[0] * s[2] + s[2] * s[2] - one),
            lam * tr + mu * (s[1] * s[1] - s[1] * s[2] + s[2] * s[2] - one),
        )
    else:
        # Stable Neo-Hookean (Smith et al. 2018): Psi = mu/2 (|F|^2 - 3) + lam/2 (J - alpha)^2,
        # alpha = 1 + mu/lam makes the rest state stress-free; no log barrier, so inversion is fine.
        alpha = one + mu / lam
        J = s[0] * s[1] * s[2]
        dJ = wp.vec3d(s[1] * s[2], s[0] * s[2], s[0] * s[1])
        c = lam * (J - alpha)
        # The constant mu^2 / (2 lam) is subtracted so the rest state has zero energy.
        psi = half * mu * (wp.dot(s, s) - wp.float64(3.0)) + half * lam * (J - alpha) * (J - alpha)
        psi = psi - half * mu * mu / lam
        dpsi = mu * s + c * dJ
        for i in range(3):
            for j in range(3):
                H[i, j] = lam * dJ[i] * dJ[j]
            H[i, i] = H[i, i] + mu
        H[0, 1] = H[0, 1] + c * s[2]
        H[1, 0] = H[1, 0] + c * s[2]
        H[0, 2] = H[0, 2] + c * s[1]
        H[2, 0] = H[2, 0] + c * s[1]
        H[1, 2] = H[1, 2] + c * s[0]
        H[2, 1] = H[2, 1] + c * s[0]
        flip = wp.vec3d(mu - c * s[2], mu - c * s[1], mu - c * s[0])
        twist = wp.vec3d(mu + c * s[2], mu + c * s[1], mu + c * s[0])
    return psi, dpsi, H, flip, twist


@wp.func
def project_spd(H: wp.mat33d):
    """Symmetric 3x3 H with negative eigenvalues clamped to zero."""
    Q = wp.mat33d()
    d = wp.vec3d()
    wp.eig3(H, Q, d)
    zero = wp.float64(0.0)
    D = wp.diag(wp.vec3d(wp.max(d[0], zero), wp.max(d[1], zero), wp.max(d[2], zero)))
    return Q * D * wp.transpose(Q)


@wp.func
def _add_pair(M: wp.mat33d, i: int, j: int, flip: wp.float64, twist: wp.float64, pa: wp.vec3d, pb: wp.vec3d):
    # Contribution of the flip and twist modes of pair (i, j) to the frame block M_ab.
    h = wp.float64(0.5)
    M[i, i] = M[i, i] + h * (flip + twist) * pa[j] * pb[j]
    M[j, j] = M[j, j] + h * (flip + twist) * pa[i] * pb[i]
    M[i, j] = M[i, j] + h * (flip - twist) * pa[j] * pb[i]
    M[j, i] = M[j, i] + h * (flip - twist) * pa[i] * pb[j]
    return M


@wp.func
def frame_block(H: wp.mat33d, flip: wp.vec3d, twist: wp.vec3d, pa: wp.vec3d, pb: wp.vec3d):
    """M_ab in the singular-vector frame: K_ab = V0 U M_ab U^T."""
    M = wp.mat33d()
    for i in range(3):
        for j in range(3):
            M[i, j] = pa[i] * H[i, j] * pb[j]
    M = _add_pair(M, 0, 1, flip[0], twist[0], pa, pb)
    M = _add_pair(M, 0, 2, flip[1], twist[1], pa, pb)
    M = _add_pair(M, 1, 2, flip[2], twist[2], pa, pb)
    return M


@wp.func
def element_gradients(dm_inv: wp.mat33d):
    """Gradients of the four linear shape functions at rest [1/m]."""
    g1 = dm_inv[0]
    g2 = dm_inv[1]
    g3 = dm_inv[2]
    return -(g1 + g2 + g3), g1, g2, g3


@wp.func
def deformation_gradient(x0: wp.vec3d, x1: wp.vec3d, x2: wp.vec3d, x3: wp.vec3d, dm_inv: wp.mat33d):
    return wp.matrix_from_cols(x1 - x0, x2 - x0, x3 - x0) * dm_inv


@wp.func
def material_element(
    x0: wp.vec3d, x1: wp.vec3d, x2: wp.vec3d, x3: wp.vec3d, Dinv: wp.mat33d, V0: wp.float64,
    kind: int, mu: wp.float64, lam: wp.float64, project: int,
):
    """Energy [J], forces (4x3) [N] and stiffness blocks (48x3, see `edge_energy`) of an intact tet."""
    F = deformation_gradient(x0, x1, x2, x3, Dinv)
    U, s, V = rotation_variant_svd(F)
    psi, dpsi, H, flip, twist = psi_derivatives(kind, mu, lam, s)
    if project != 0:
        H = project_spd(H)
        zero = wp.float64(0.0)
        flip = wp.vec3d(wp.max(flip[0], zero), wp.max(flip[1], zero), wp.max(flip[2], zero))
        twist = wp.vec3d(wp.max(twist[0], zero), wp.max(twist[1], zero), wp.max(twist[2], zero))
    P = U * wp.diag(dpsi) * wp.transpose(V)
    g0, g1, g2, g3 = element_gradients(Dinv)
    g = wp.matrix_from_rows(g0, g1, g2, g3)  # row a = g_a, as a 4x3 matrix
    p = g * V  # row a = V^T g_a
    Ut = wp.transpose(U)
    forces = wp.matrix(shape=(4, 3), dtype=wp.float64)
    blocks = wp.matrix(shape=(48, 3), dtype=wp.float64)
    for a in range(4):
        forces[a] = V0 * (P * g[a])
        for b in range(4):
            Kab = V0 * (U * frame_block(H, flip, twist, p[a], p[b]) * Ut)
            for r in range(3):
                blocks[12 * a + 3 * b + r] = Kab[r]
    return V0 * psi, forces, blocks


@wp.func
def free_projection(fixed_bits: wp.int32):
    """diag(1 - bit k) for a node's Dirichlet bits (bit k set: component k is prescribed)."""
    one = wp.float64(1.0)
    zero = wp.float64(0.0)
    return wp.diag(wp.vec3d(
        wp.where((fixed_bits & 1) != 0, zero, one),
        wp.where((fixed_bits & 2) != 0, zero, one),
        wp.where((fixed_bits & 4) != 0, zero, one),
    ))


@wp.func
def constrained_block(K: wp.mat33d, Pa: wp.mat33d, Pb: wp.mat33d, diagonal: int):
    """A stiffness block with Dirichlet rows and columns removed: Pa K Pb. A node's own diagonal
    block also keeps its prescribed components' sub-block (I - P) K (I - P), decoupled from the
    free ones, so the row stays non-singular even in a static solve without mass."""
    Kc = Pa * K * Pb
    if diagonal != 0:
        Q = wp.identity(3, dtype=wp.float64) - Pa
        Kc = Kc + Q * K * Q
    return Kc


@wp.func
def damage_mask(e: int, tet_edges: wp.array2d(dtype=wp.int32), damaged: wp.array(dtype=wp.int32)):
    """(any edge damaged, intact flags of the 6 edges as 1.0 / 0.0)."""
    intact = vec6d()
    any_damage = int(0)
    if damaged.shape[0] > 0:
        for k in range(6):
            if damaged[tet_edges[e, k]] != 0:
                any_damage = 1
            else:
                intact[k] = wp.float64(1.0)
    return any_damage, intact


@wp.kernel
def evaluate_elements(
    x: wp.array(dtype=wp.vec3d),
    w: wp.array(dtype=wp.vec3d),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=wp.mat33d),
    rest_volume: wp.array(dtype=wp.float64),
    mu: wp.array(dtype=wp.float64),
    lam: wp.array(dtype=wp.float64),
    material_kind: int,
    project: int,
    hessian_scale: wp.float64,
    block_index: wp.array2d(dtype=wp.int32),
    fixed: wp.array(dtype=wp.int32),
    tet_edges: wp.array2d(dtype=wp.int32),
    damaged: wp.array(dtype=wp.int32),
    edge_inv_len2: wp.array(dtype=vec6d),
    edge_stiffness: wp.array(dtype=mat66d),
    energy: wp.array(dtype=wp.float64),
    f_int: wp.array(dtype=wp.vec3d),
    kw: wp.array(dtype=wp.vec3d),
    blocks: wp.array(dtype=wp.mat33d),
):
    """Per tet: energy [J], internal force f_int = dE/dx [N], K w and hessian_scale * K into `blocks`.

    w: a per-node vector (e.g. dt^2 v) whose product with the element stiffness K w is needed on
    the right-hand side; pass zeros when unused. blocks: BSR values of the system matrix; the 16
    blocks of tet e go to block_index[e, 4a + b]. Dirichlet components (bits of `fixed`: 1 x, 2 y,
    4 z) have their rows and columns removed (see `constrained_block`). An empty `blocks` array
    skips the stiffness scatter (energy and force only).
    Fracture: with a non-empty `damaged` (per mesh edge), a tet with a damaged edge uses the
    edge-strain energy psi* of `edge_energy` (zeta, eq. 2) instead of its material model.
    """
    e = wp.tid()
    t = tets[e]
    x0, x1, x2, x3 = x[t[0]], x[t[1]], x[t[2]], x[t[3]]
    V0 = rest_volume[e]
    any_damage, intact = damage_mask(e, tet_edges, damaged)
    psi = wp.float64(0.0)
    forces = wp.matrix(shape=(4, 3), dtype=wp.float64)
    K = wp.matrix(shape=(48, 3), dtype=wp.float64)
    if any_damage != 0:
        psi, forces, K, s_edge = edge_energy(x0, x1, x2, x3, edge_inv_len2[e], edge_stiffness[e], intact, V0, project)
    else:
        psi, forces, K = material_element(x0, x1, x2, x3, dm_inv[e], V0, material_kind, mu[e], lam[e], project)

    wp.atomic_add(energy, 0, psi)
    have_blocks = blocks.shape[0] > 0
    for a in range(4):
        wp.atomic_add(f_int, t[a], forces[a])
        kwa = wp.vec3d()
        Pa = free_projection(fixed[t[a]])
        for b in range(4):
            Kab = wp.matrix_from_rows(K[12 * a + 3 * b], K[12 * a + 3 * b + 1], K[12 * a + 3 * b + 2])
            kwa = kwa + Kab * w[t[b]]
            if have_blocks:
                Kc = constrained_block(Kab, Pa, free_projection(fixed[t[b]]), int(a == b))
                wp.atomic_add(blocks, block_index[e, 4 * a + b], hessian_scale * Kc)
        wp.atomic_add(kw, t[a], kwa)


@wp.kernel
def element_stress(
    x: wp.array(dtype=wp.vec3d),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=wp.mat33d),
    mu: wp.array(dtype=wp.float64),
    lam: wp.array(dtype=wp.float64),
    material_kind: int,
    tet_edges: wp.array2d(dtype=wp.int32),
    damaged: wp.array(dtype=wp.int32),
    edge_inv_len2: wp.array(dtype=vec6d),
    edge_stiffness: wp.array(dtype=mat66d),
    stress: wp.array(dtype=wp.mat33d),
):
    """Cauchy stress sigma = P F^T / J [Pa] of each tet (of psi* where it is damaged).

    Inverted or nearly collapsed tets (J < 0.05) report zero: their Cauchy stress is meaningless
    and they are under compression, which never breaks an edge.
    """
    e = wp.tid()
    t = tets[e]
    x0, x1, x2, x3 = x[t[0]], x[t[1]], x[t[2]], x[t[3]]
    Dinv = dm_inv[e]
    F = deformation_gradient(x0, x1, x2, x3, Dinv)
    J = wp.determinant(F)
    if J < wp.float64(0.05):
        stress[e] = wp.mat33d()
        return
    any_damage, intact = damage_mask(e, tet_edges, damaged)
    P = wp.mat33d()
    if any_damage != 0:
        psi, forces, K, s_edge = edge_energy(x0, x1, x2, x3, edge_inv_len2[e], edge_stiffness[e], intact, wp.float64(1.0), 0)
        P = F * edge_second_piola(s_edge, Dinv)
    else:
        U, s, V = rotation_variant_svd(F)
        psi, dpsi, H, flip, twist = psi_derivatives(material_kind, mu[e], lam[e], s)
        P = U * wp.diag(dpsi) * wp.transpose(V)
    stress[e] = (P * wp.transpose(F)) / J
