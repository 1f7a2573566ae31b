"""Preconditioned CG whose convergence test runs on the device: no host round trip per iteration.

`linear_solvers.FlexibleCG` reads five numbers back after every iteration to decide whether to
stop; that synchronisation costs more than an iteration at these sizes and keeps the solve out
of a CUDA graph. `DeviceCG` performs the same iterations (the same kernels' arithmetic, the same
flexible beta) but keeps the iteration count and the stop flag in device memory and loops with
`wp.capture_while`: inside a graph capture that is a conditional graph node (CUDA 12.4+), on the
CPU an APIC while-op, and outside a capture a host loop over the same flag. So the whole solve,
to a relative residual |b - A x| <= tol |b| with at most `maxiter` iterations, can be captured
and replayed, and the counts are read only when someone asks (`counts`).

Per iteration: one preconditioner application, three fused launches (as FlexibleCG) and one
single-thread launch that tests convergence.
"""

from __future__ import annotations

import warp as wp

from gfem_sim.errors import SolverError
from gfem_sim.linalg.linear_solvers import _fcg_start  # r = b - A x, r_prev = p = 0, and the start norms

__all__ = ["DeviceCG"]

# ctl (int32): [0] loop flag (1: iterate), [1] iteration of this solve, [2] iterations summed over
# solves since `reset_counts`, [3] 1 while every solve since then converged.
# norms (float64): [0] b.b, [1] r.r at the start ([2], FlexibleCG's energy, is not used here).


@wp.kernel
def _begin(norms: wp.array(dtype=wp.float64), tol: wp.float64, ctl: wp.array(dtype=wp.int32), residual: wp.array(dtype=wp.float64)):
    bb = norms[0]
    rel = wp.float64(0.0)
    if bb > wp.float64(0.0):
        rel = wp.sqrt(norms[1] / bb)
    residual[0] = rel
    ctl[1] = 0
    if not (wp.isfinite(bb) and wp.isfinite(norms[1])):
        ctl[0] = 0
        ctl[3] = 0
        residual[0] = wp.float64(wp.nan)
    elif rel <= tol:  # also b = 0 (then x = 0 solves it, and x starts at zero)
        ctl[0] = 0
    else:
        ctl[0] = 1


@wp.kernel
def _dots(
    z: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.vec3d),
    r_prev: wp.array(dtype=wp.vec3d),
    ctl: wp.array(dtype=wp.int32),
    rz: wp.array(dtype=wp.float64),
    zr: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    it = ctl[1]
    wp.atomic_add(rz, it, wp.dot(z[i], r[i]))
    wp.atomic_add(zr, it, wp.dot(z[i], r_prev[i]))


@wp.kernel
def _direction(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    z: wp.array(dtype=wp.vec3d),
    rz: wp.array(dtype=wp.float64),
    zr: wp.array(dtype=wp.float64),
    ctl: wp.array(dtype=wp.int32),
    p: wp.array(dtype=wp.vec3d),
    ap: wp.array(dtype=wp.vec3d),
    pap: wp.array(dtype=wp.float64),
):
    # p_new = z + beta p_old, flexible beta = z_k.(r_k - r_{k-1}) / z_{k-1}.r_{k-1}, and A p_new.
    # p is (2, n): the old direction in row it % 2, the new one into row (it + 1) % 2.
    i = wp.tid()
    it = ctl[1]
    old = it % 2
    new = 1 - old
    beta = wp.float64(0.0)
    if it > 0:
        if rz[it - 1] > wp.float64(0.0):
            beta = (rz[it] - zr[it]) / rz[it - 1]
    acc = wp.vec3d()
    for k in range(offsets[i], offsets[i + 1]):
        j = columns[k]
        acc = acc + values[k] * (z[j] + beta * p[old * (p.shape[0] // 2) + j])
    pi = z[i] + beta * p[old * (p.shape[0] // 2) + i]
    p[new * (p.shape[0] // 2) + i] = pi
    ap[i] = acc
    wp.atomic_add(pap, it, wp.dot(pi, acc))


@wp.kernel
def _update(
    p: wp.array(dtype=wp.vec3d),
    ap: wp.array(dtype=wp.vec3d),
    rz: wp.array(dtype=wp.float64),
    pap: wp.array(dtype=wp.float64),
    ctl: wp.array(dtype=wp.int32),
    x: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.vec3d),
    r_prev: wp.array(dtype=wp.vec3d),
    rr: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    it = ctl[1]
    new = 1 - it % 2
    alpha = wp.float64(0.0)
    if pap[it] > wp.float64(0.0):
        alpha = rz[it] / pap[it]
    pi = p[new * (p.shape[0] // 2) + i]
    x[i] = x[i] + alpha * pi
    ri = r[i]
    r_prev[i] = ri
    ri = ri - alpha * ap[i]
    r[i] = ri
    wp.atomic_add(rr, it, wp.dot(ri, ri))


@wp.kernel
def _check(
    norms: wp.array(dtype=wp.float64),
    rz: wp.array(dtype=wp.float64),
    pap: wp.array(dtype=wp.float64),
    rr: wp.array(dtype=wp.float64),
    tol: wp.float64,
    maxiter: int,
    ctl: wp.array(dtype=wp.int32),
    residual: wp.array(dtype=wp.float64),
):
    it = ctl[1]
    rel = wp.sqrt(rr[it] / norms[0])
    residual[0] = rel
    ctl[1] = it + 1
    ctl[2] = ctl[2] + 1
    if not (rz[it] > wp.float64(0.0) and pap[it] > wp.float64(0.0) and wp.isfinite(rr[it])):  # breakdown or NaN
        ctl[0] = 0
        ctl[3] = 0
    elif rel <= tol:
        ctl[0] = 0
    elif it + 1 >= maxiter:
        ctl[0] = 0
        ctl[3] = 0


class DeviceCG:
    """CG on 3x3-block BSR systems to |b - A x| <= tol |b| (at most maxiter iterations), with a
    symmetric positive definite preconditioner `precondition(r, z)` (z = B r) that only launches
    device work; x is the initial guess (zero, in the Newton solves) and the solution.

    The flexible (Polak-Ribiere) beta tolerates a preconditioner that varies slightly between
    applications, as a V-cycle whose coarsest level runs a fixed number of CG iterations does.
    `solve` may be called inside a graph capture. After it (outside any capture), `counts()`
    gives the iterations summed over the solves since `reset_counts()` and whether all of them
    converged, `last_residual()` the relative residual of the last solve.
    """

    name = "device_cg"
    capturable = True

    def __init__(self, n: int, device, tol: float = 1e-6, maxiter: int = 200):
        if maxiter < 1:
            raise SolverError(f"cg maxiter is {maxiter}; it must be >= 1")
        if not 0.0 < tol < 1.0:
            raise SolverError(f"cg tolerance is {tol}; it must be in (0, 1)")
        self.tol, self.maxiter, self.device = float(tol), int(maxiter), device
        self.r = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.r_prev = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.z = wp.zeros(n, dtype=wp.vec3d, device=device)
        self.p = wp.zeros(2 * n, dtype=wp.vec3d, device=device)
        self.ap = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._norms = wp.zeros(3, dtype=wp.float64, device=device)
        self._scalars = wp.zeros((4, self.maxiter), dtype=wp.float64, device=device)  # rz, zr, pap, rr per iteration
        self._ctl = wp.array([0, 0, 0, 1], dtype=wp.int32, device=device)
        self._residual = wp.zeros(1, dtype=wp.float64, device=device)

    def reset_counts(self) -> None:
        """Zero the summed iteration count (a launch: may be captured with the step)."""
        wp.launch(_reset_counts, dim=1, outputs=[self._ctl], device=self.device)

    def solve(self, A, b, x, precondition) -> None:
        n, dev = A.nrow, self.device
        self._norms.zero_()
        self._scalars.zero_()
        rz, zr, pap, rr = (self._scalars[k] for k in range(4))
        wp.launch(_fcg_start, dim=n, inputs=[A.offsets, A.columns, A.values, b, x], outputs=[self.r, self.r_prev, self.p, self._norms], device=dev)
        wp.launch(_begin, dim=1, inputs=[self._norms, self.tol], outputs=[self._ctl, self._residual], device=dev)

        def iteration():
            precondition(self.r, self.z)
            wp.launch(_dots, dim=n, inputs=[self.z, self.r, self.r_prev, self._ctl], outputs=[rz, zr], device=dev)
            wp.launch(_direction, dim=n, inputs=[A.offsets, A.columns, A.values, self.z, rz, zr, self._ctl],
                      outputs=[self.p, self.ap, pap], device=dev)
            wp.launch(_update, dim=n, inputs=[self.p, self.ap, rz, pap, self._ctl], outputs=[x, self.r, self.r_prev, rr], device=dev)
            wp.launch(_check, dim=1, inputs=[self._norms, rz, pap, rr, self.tol, self.maxiter], outputs=[self._ctl, self._residual], device=dev)

        wp.capture_while(self._ctl[:1], iteration)  # the flag alone: uncaptured, Warp 1.19 copies the whole array to a 1-int buffer

    def counts(self) -> tuple[int, bool]:
        """(iterations summed over the solves since reset_counts, whether every one converged)."""
        ctl = self._ctl.numpy()
        return int(ctl[2]), bool(ctl[3])

    def last_residual(self) -> float:
        return float(self._residual.numpy()[0])


@wp.kernel
def _reset_counts(ctl: wp.array(dtype=wp.int32)):
    ctl[0] = 0
    ctl[1] = 0
    ctl[2] = 0
    ctl[3] = 1

