"""Explicit time integration: symplectic (semi-implicit) Euler with lumped mass.

    solver = SolverExplicit(model, substeps=20)    # or make_solver("explicit", model, substeps=20)
    solver.step(state_0, state_1, control, dt)     # dt split into 20 explicit substeps

Per substep h = dt / substeps (M lumped, f_int = dE/dx from `evaluate_elements` plus the tools'
penalty contact, both at the current positions):

    v' = (v + h M^-1 (M g + f_ext - f_int(x) - beta K(x) v)) / (1 + h alpha)
    x' = x + h v'

The velocity is updated first and the positions move with the new velocity (symplectic Euler:
energy oscillates about its true value instead of drifting while h is below the stability
limit). Rayleigh alpha damping is taken implicitly (it is a diagonal, so that costs nothing and
never destabilises); beta damping is explicit, and tightens the stability limit. Dirichlet
components take `control.fixed_velocity`. Stable only below the CFL limit
`critical_time_step` (about h_min / c): it is the method that fails where the implicit solvers
do not, a reference for the stability map (gfem_app/bench/stability.py), not a production integrator.

Contact: `Control` holds each tool at its end-of-step pose (the implicit solvers' convention),
so every substep of a step sees the tool there. The penalty stiffness kappa A_i (kappa = 100 E / h
by default) is ~100 times an element's, so contact lowers the stable h about tenfold.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError
from gfem_sim.fem.elasticity import free_projection
from gfem_sim.fem.material import lame_parameters
from gfem_sim.solvers.base import Solver

__all__ = ["SolverExplicit", "critical_time_step", "wave_speed"]


@wp.kernel
def symplectic_euler(
    mass: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    fixed_velocity: wp.array(dtype=wp.vec3d),
    gravity: wp.vec3d,
    external_force: wp.array(dtype=wp.vec3d),
    f_int: wp.array(dtype=wp.vec3d),
    kv: wp.array(dtype=wp.vec3d),
    h: wp.float64,
    alpha: wp.float64,
    beta: wp.float64,
    x: wp.array(dtype=wp.vec3d),
    v: wp.array(dtype=wp.vec3d),
):
    """One substep in place: v += h a (alpha implicit), x += h v; Dirichlet components prescribed."""
    i = wp.tid()
    P = free_projection(fixed[i])
    a = gravity + (external_force[i] - f_int[i] - beta * kv[i]) / mass[i]
    v_free = (v[i] + h * a) / (wp.float64(1.0) + h * alpha)
    v_new = P * v_free + (wp.identity(3, dtype=wp.float64) - P) * fixed_velocity[i]
    v[i] = v_new
    x[i] = x[i] + h * v_new


def wave_speed(material) -> float:
    """P-wave speed c = sqrt((lambda + 2 mu) / rho) [m/s] of the linearised material."""
    mu, lam = lame_parameters(material.youngs_modulus, material.poisson_ratio)
    return float(np.sqrt((lam + 2.0 * mu) / material.density))


def critical_time_step(mesh, material) -> float:
    """CFL estimate of the largest stable explicit step [s]: dt_crit ~ h_min / c.

    h_min: the smallest tet altitude, 3 V / (largest face area) [m] (the shortest distance a
    wave crosses an element); c: `wave_speed`. For a 1D bar of lumped-mass linear elements
    h / c is exact; on the Kuhn box meshes the measured limit is close to it (tests/test_stability.py
    checks that 0.3 dt_crit is stable and 3 dt_crit blows up). Contact and Rayleigh beta
    damping lower it further (see the module docstring). nu -> 0.5 sends c, and so 1 / dt_crit,
    to infinity.
    """
    X = mesh.vertices[mesh.tets]  # (m, 4, 3)
    faces = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    area = np.stack([0.5 * np.linalg.norm(np.cross(X[:, b] - X[:, a], X[:, c] - X[:, a]), axis=1) for a, b, c in faces], axis=1)
    h_min = float(np.min(3.0 * np.abs(mesh.volumes) / area.max(axis=1)))
    return h_min / wave_speed(material)


class SolverExplicit(Solver):
    """Symplectic Euler with lumped mass, `substeps` explicit substeps per step (see the module).

    The element and contact evaluation is the base `Solver`'s, so `elastic_energy`,
    `contact_wrench` and `reaction_forces` behave as for the implicit solvers; the haptic local
    model (haptics/local_model.py) assembles its own implicit system for it.
    """

    name = "explicit"

    def __init__(self, model, substeps: int = 1, use_graph: bool = True):
        if int(substeps) != substeps or substeps < 1:
            raise SolverError(f"substeps is {substeps!r}; it must be an integer >= 1")
        super().__init__(model, use_graph=use_graph)
        self.substeps = int(substeps)

    def _step(self, state_in, state_out, control, dt):
        wp.copy(state_out.positions, state_in.positions)
        wp.copy(state_out.velocities, state_in.velocities)
        self._carry_state(state_in, state_out)
        h = dt / self.substeps
        for _ in range(self.substeps):
            self._substep(state_out, control, h)

    def _substep(self, state, control, h):
        model, mat = self.model, self.model.material
        x, v = state.positions, state.velocities
        self._fracture_and_flow(x, state)  # at the substep's start, as the implicit step does per step
        self.energy.zero_()
        self.f_int.zero_()
        self.kw.zero_()
        # w = v: kw = K v, the stiffness-proportional damping force (scaled by beta below); tools and
        # springs as in the implicit step (forces only: no blocks).
        self._evaluate(x, v, 0.0, self._no_blocks, control=control)
        wp.launch(
            symplectic_euler,
            dim=model.node_count,
            inputs=[model.mass, model.fixed, control.fixed_velocity, wp.vec3d(*model.gravity), control.external_force,
                    self.f_int, self.kw, h, mat.rayleigh_alpha, mat.rayleigh_beta],
            outputs=[x, v],
            device=model.device,
        )
