"""Assembly of the Newton system of one backward-Euler step (paper eq. 3 and 8), on the device.

With Rayleigh damping D = alpha M + beta K, a Newton iterate v_k and the point of linearisation
(x_lin, v_lin) with x_lin = x_t + dt v_lin:

    A = (1 + dt alpha) M + (dt^2 + dt beta) K(x_lin)
    b = dt (f_ext - f_int(x_lin)) - M ((1 + dt alpha) v_k - v_t) - K(x_lin) w,
    w = dt^2 (v_k - v_lin) + dt beta v_k

The first iteration linearises at x_t itself (v_lin = 0, v_k = v_t), which gives exactly eq. 3:
A dv = dt (f_ext - f_int - dt K v_t); later iterations linearise at the current iterate
(v_lin = v_k), which is Newton's method on the backward-Euler equations. Dirichlet rows have
b = 0 (per component: a node may be held along some axes only), so their dv stays 0 and their
imposed velocity is kept.
"""

import warp as wp

from gfem_sim.fem.elasticity import free_projection

__all__ = ["add_mass", "begin_step", "build_rhs", "finish_step", "linearization_point", "update_positions", "update_velocity"]


@wp.kernel
def begin_step(
    v_t: wp.array(dtype=wp.vec3d),
    fixed: wp.array(dtype=wp.int32),
    fixed_velocity: wp.array(dtype=wp.vec3d),
    v_k: wp.array(dtype=wp.vec3d),
):
    i = wp.tid()
    P = free_projection(fixed[i])
    v_k[i] = P * v_t[i] + (wp.identity(3, dtype=wp.float64) - P) * fixed_velocity[i]


@wp.kernel
def linearization_point(
    x_t: wp.array(dtype=wp.vec3d),
    v_k: wp.array(dtype=wp.vec3d),
    dt: wp.float64,
    beta: wp.float64,
    first: int,
    x_lin: wp.array(dtype=wp.vec3d),
    w: wp.array(dtype=wp.vec3d),
    x_end: wp.array(dtype=wp.vec3d),
):
    """Where to linearise: x_lin (x_t in the first iteration, eq. 3); x_end = x_t + dt v_k is the
    current iterate's end-of-step position. (Linearising the contact at x_end in the first
    iteration was tried: with an exact linear solve it made resting contact chatter between two
    states, so contact is linearised at x_lin like the elastic forces.)"""
    i = wp.tid()
    x_end[i] = x_t[i] + dt * v_k[i]
    if first != 0:
        x_lin[i] = x_t[i]
        w[i] = (dt * dt + dt * beta) * v_k[i]
    else:
        x_lin[i] = x_end[i]
        w[i] = (dt * beta) * v_k[i]


@wp.kernel
def add_mass(
    mass: wp.array(dtype=wp.float64),
    diag_index: wp.array(dtype=wp.int32),
    mass_scale: wp.float64,
    values: wp.array(dtype=wp.mat33d),
):
    i = wp.tid()
    m = mass_scale * mass[i]
    values[diag_index[i]] = values[diag_index[i]] + wp.diag(wp.vec3d(m, m, m))


@wp.kernel
def build_rhs(
    mass: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    gravity: wp.vec3d,
    external_force: wp.array(dtype=wp.vec3d),
    f_int: wp.array(dtype=wp.vec3d),
    kw: wp.array(dtype=wp.vec3d),
    v_t: wp.array(dtype=wp.vec3d),
    v_k: wp.array(dtype=wp.vec3d),
    force_scale: wp.float64,
    inertia_scale: wp.float64,
    damping_factor: wp.float64,
    b: wp.array(dtype=wp.vec3d),
):
    """b = force_scale (m g + f_ext - f_int) - inertia_scale m (damping_factor v_k - v_t) - K w."""
    i = wp.tid()
    m = mass[i]
    f = m * gravity + external_force[i] - f_int[i]
    b[i] = free_projection(fixed[i]) * (force_scale * f - (inertia_scale * m) * (damping_factor * v_k[i] - v_t[i]) - kw[i])


@wp.kernel
def update_velocity(dv: wp.array(dtype=wp.vec3d), v_k: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    v_k[i] = v_k[i] + dv[i]


@wp.kernel
def update_positions(dx: wp.array(dtype=wp.vec3d), step: wp.float64, x: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    x[i] = x[i] + step * dx[i]


@wp.kernel
def finish_step(
    x_t: wp.array(dtype=wp.vec3d),
    v_k: wp.array(dtype=wp.vec3d),
    dt: wp.float64,
    x_out: wp.array(dtype=wp.vec3d),
    v_out: wp.array(dtype=wp.vec3d),
):
    i = wp.tid()
    v = v_k[i]
    x_out[i] = x_t[i] + dt * v
    v_out[i] = v
