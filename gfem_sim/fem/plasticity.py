"""Ductile (plastic) flow: a dent stays, a sculpted shape becomes the new rest shape.

Multiplicative split F = Fe Fp (Simo 1992), not an additive split of strains: sculpting and
retraction turn elements through large rotations and strains, where an additive small-strain
split is not frame-indifferent (a rigid rotation would register as plastic strain). The elastic
energy is the material's, evaluated at Fe = F Fp^-1. Since F = Ds Dm^-1, that is the same
element with the rest edge matrix Dm^-1 replaced by Dm^-1 Fp^-1: the plastic state (`PlasticState`,
part of each `State`) carries its own `dm_inv`, which assembly and contact stiffness read in place
of the model's.

Flow rule (J2, von Mises, on the Hencky strain eps = log of Fe's principal stretches): with
eps_eq = sqrt(2/3) |dev eps| (equal to the strain of a uniaxial, volume-preserving stretch),
the yield condition is eps_eq <= y, y = yield_strain + hardening * alpha, alpha the accumulated
equivalent plastic strain. Above it the deviatoric part is returned radially onto the yield
surface (linear isotropic hardening: d_alpha = (eps_eq - y) / (1 + hardening)). This is the
exact return map of a Hencky material and a close one for the stable Neo-Hookean energy at the
few-percent elastic strains below yield. Only the deviator flows, so det Fp = 1: plastic flow
preserves volume, as clay and soft tissue do.

When: at the start of every step, on the start-of-step positions (like the fracture pass), so a
step that is rolled back and retried sees the same plastic state (the map is idempotent: a
returned state lies on the yield surface). Inverted or collapsed elements do not flow (their
log strain is undefined; the elastic energy first has to un-invert them).

Ductile fracture: once alpha passes `fracture_strain`, the element's six edges are damaged
(graph-based FEM, fracture.py): the damaged element switches to the edge-strain energy.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.fem.elasticity import deformation_gradient, rotation_variant_svd

__all__ = ["PlasticState", "Plasticity", "return_map"]

_SQRT_TWO_THIRDS = wp.constant(wp.float64(0.816496580927726))


@wp.kernel
def return_map(
    x: wp.array(dtype=wp.vec3d),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv_rest: wp.array(dtype=wp.mat33d),
    yield_strain: wp.float64,
    hardening: wp.float64,
    fracture_strain: wp.float64,
    tet_edges: wp.array2d(dtype=wp.int32),
    fp_inv: wp.array(dtype=wp.mat33d),
    alpha: wp.array(dtype=wp.float64),
    dm_inv: wp.array(dtype=wp.mat33d),
    damage: wp.array(dtype=wp.int32),
):
    """Per tet: project Fe onto the yield surface, update Fp^-1, alpha and dm_inv = Dm^-1 Fp^-1;
    damage the tet's edges once alpha >= fracture_strain (fracture_strain <= 0: never)."""
    e = wp.tid()
    t = tets[e]
    F = deformation_gradient(x[t[0]], x[t[1]], x[t[2]], x[t[3]], dm_inv_rest[e])
    Fe = F * fp_inv[e]
    U, s, V = rotation_variant_svd(Fe)
    if s[2] <= wp.float64(1.0e-6):
        return
    eps = wp.vec3d(wp.log(s[0]), wp.log(s[1]), wp.log(s[2]))
    mean = (eps[0] + eps[1] + eps[2]) / wp.float64(3.0)
    dev = eps - wp.vec3d(mean, mean, mean)
    equivalent = _SQRT_TWO_THIRDS * wp.length(dev)
    y = yield_strain + hardening * alpha[e]
    if equivalent <= y:
        return
    flow = (equivalent - y) / (wp.float64(1.0) + hardening)
    scale = (equivalent - flow) / equivalent
    # Fp_new^-1 = F^-1 Fe_new = Fp^-1 Fe^-1 Fe_new = Fp^-1 V diag(s_new / s) V^T
    ratio = wp.vec3d(
        wp.exp((scale - wp.float64(1.0)) * dev[0]),
        wp.exp((scale - wp.float64(1.0)) * dev[1]),
        wp.exp((scale - wp.float64(1.0)) * dev[2]),
    )
    inv = fp_inv[e] * V * wp.diag(ratio) * wp.transpose(V)
    fp_inv[e] = inv
    alpha[e] = alpha[e] + flow
    dm_inv[e] = dm_inv_rest[e] * inv
    if fracture_strain > wp.float64(0.0) and alpha[e] >= fracture_strain:
        for k in range(6):
            damage[tet_edges[e, k]] = 1


class PlasticState:
    """The plastic state of every tet, part of a `State` (it changes every step, like damage)."""

    def __init__(self, model):
        m, device = model.tet_count, model.device
        self.fp_inv = wp.array(np.tile(np.eye(3), (m, 1, 1)), dtype=wp.mat33d, device=device)
        """Inverse plastic deformation Fp^-1 of each tet, (tet_count,), mat33d."""
        self.alpha = wp.zeros(m, dtype=wp.float64, device=device)
        """Accumulated equivalent plastic strain of each tet [-], (tet_count,), float64."""
        self.dm_inv = wp.clone(model.dm_inv)
        """The rest shape the elastic energy sees, Dm^-1 Fp^-1 [1/m], (tet_count,), mat33d."""

    def assign(self, other: "PlasticState") -> None:
        wp.copy(self.fp_inv, other.fp_inv)
        wp.copy(self.alpha, other.alpha)
        wp.copy(self.dm_inv, other.dm_inv)


class Plasticity:
    """A model's plastic flow: its parameters and the per-step return map (`apply`)."""

    def __init__(self, model, yield_strain: float, hardening: float = 0.0, fracture_strain: float | None = None):
        self.model = model
        self.yield_strain = float(yield_strain)
        self.hardening = float(hardening)
        self.fracture_strain = None if fracture_strain is None else float(fracture_strain)

    @property
    def can_break(self) -> bool:
        return self.fracture_strain is not None

    def apply(self, positions: wp.array, plastic: PlasticState, damage: wp.array) -> None:
        """Return-map every tet at `positions`, updating `plastic` in place; ductile fracture
        writes `damage` (per mesh edge)."""
        model = self.model
        wp.launch(
            return_map,
            dim=model.tet_count,
            inputs=[positions, model.tets, model.dm_inv, self.yield_strain, self.hardening,
                    -1.0 if self.fracture_strain is None else self.fracture_strain, model.tet_edges],
            outputs=[plastic.fp_inv, plastic.alpha, plastic.dm_inv, damage],
            device=model.device,
        )
