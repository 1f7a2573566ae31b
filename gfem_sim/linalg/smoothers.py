"""Fine-level smoothers for the Galerkin multigrid (and the Jacobi-only baseline).

All three work on block rows (3x3 per node) and run entirely on the device, so a V-cycle can be
captured in a CUDA graph:
- `JacobiSmoother`: l1 block Jacobi, x += D_l1^-1 (b - A x) with D_l1 = D + sum_j |A_ij| I (or
  classic damped Jacobi with omega, `l1=False`).
- `GaussSeidelSmoother`: symmetric multicolour block Gauss-Seidel (a forward sweep over the
  colours, then a backward one), colours from Warp's graph colouring of the mesh edges.
- `ChebyshevSmoother`: Chebyshev-accelerated block Jacobi on [lmax/ratio, lmax] of D^-1 A, lmax
  from a few warm-started power iterations each time the matrix changes (Adams et al. 2003).

Why l1-Jacobi by default. A step that solves A dv = b only approximately, dv = B b, stays stable
only if B never overshoots: for a stiff mode (dt^2 K >> M) with theta the eigenvalue of B A, the
backward-Euler step's amplification is |mu|^2 = 1 - theta for theta <= 1, and |mu| > 1 once
theta > 4/3. Three sweeps of Jacobi with omega = 0.67 give theta = 1 - (1 - omega lam)^3 = 1.53
for lam(D^-1 A) = 2.7 (a typical tet mesh): the paper's cycle with one V-cycle per step then blows
up from any rough initial velocity (measured on the hanging sphere and the block). l1-Jacobi has
lam(D_l1^-1 A) in (0, 1], so theta in (0, 1] for any number of sweeps; symmetric Gauss-Seidel and
the Galerkin coarse correction are non-overshooting too.
"""

from __future__ import annotations

import numpy as np
import warp as wp
import warp.utils

from gfem_sim.errors import SolverError
from gfem_sim.linalg import sparse as linalg

__all__ = ["SMOOTHERS", "ChebyshevSmoother", "GaussSeidelSmoother", "JacobiSmoother", "make_smoother"]


class JacobiSmoother:
    name = "jacobi"

    def __init__(self, n: int, device, diag_index: wp.array, omega: float = 1.0, block=(wp.vec3d, wp.mat33d), l1: bool = True):
        if not 0.0 < omega <= 1.0:
            raise SolverError(f"smoother omega is {omega}; it must be in (0, 1]")
        vec, mat = block
        self.omega = omega
        self.l1 = l1
        self.diag_index = diag_index
        self.dinv = wp.zeros(n, dtype=mat, device=device)
        """Inverse diagonal blocks, shape (n,)."""
        self._tmp = wp.zeros(n, dtype=vec, device=device)

    def prepare(self, A) -> None:
        linalg.block_inverse_diagonal(A, self.diag_index, self.dinv, l1=self.l1)

    def smooth(self, A, b, x, sweeps: int) -> None:
        src, dst = x, self._tmp
        for _ in range(sweeps):
            linalg.jacobi_sweep(A, self.dinv, b, src, dst, self.omega)
            src, dst = dst, src
        if src is not x:
            wp.copy(x, src)


@wp.kernel
def _gauss_seidel_colour(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    dinv: wp.array(dtype=wp.mat33d),
    nodes: wp.array(dtype=wp.int32),
    first: int,
    b: wp.array(dtype=wp.vec3d),
    x: wp.array(dtype=wp.vec3d),
):
    i = nodes[first + wp.tid()]
    r = b[i]
    for k in range(offsets[i], offsets[i + 1]):
        j = columns[k]
        if j != i:
            r = r - values[k] * x[j]
    x[i] = dinv[i] * r


class GaussSeidelSmoother:
    name = "gauss_seidel"

    def __init__(self, mesh, device, diag_index: wp.array):
        colours = wp.zeros(mesh.node_count, dtype=wp.int32, device="cpu")
        edges = wp.array(mesh.edges.astype(np.int32), dtype=wp.int32, device="cpu")
        count = warp.utils.graph_coloring_assign(edges, colours)
        groups = warp.utils.graph_coloring_get_groups(colours, count, return_wp_array=False)
        self.colour_sizes = [int(g.shape[0]) for g in groups]
        self.colour_starts = np.concatenate([[0], np.cumsum(self.colour_sizes)[:-1]]).astype(int).tolist()
        self.nodes = wp.array(np.concatenate(groups).astype(np.int32), dtype=wp.int32, device=device)
        self.diag_index = diag_index
        self.dinv = wp.zeros(mesh.node_count, dtype=wp.mat33d, device=device)

    @property
    def colour_count(self) -> int:
        return len(self.colour_sizes)

    def prepare(self, A) -> None:
        linalg.block_inverse_diagonal(A, self.diag_index, self.dinv)

    def _sweep(self, A, b, x, order) -> None:
        for c in order:
            wp.launch(
                _gauss_seidel_colour,
                dim=self.colour_sizes[c],
                inputs=[A.offsets, A.columns, A.values, self.dinv, self.nodes, self.colour_starts[c], b],
                outputs=[x],
                device=A.device,
            )

    def smooth(self, A, b, x, sweeps: int) -> None:
        forward = list(range(self.colour_count))
        for _ in range(sweeps):
            self._sweep(A, b, x, forward)
            self._sweep(A, b, x, forward[::-1])


@wp.kernel
def _power_step(
    dinv: wp.array(dtype=wp.mat33d),
    ax: wp.array(dtype=wp.vec3d),
    xax: wp.array(dtype=wp.float64),
    xdx: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.vec3d),
    lmax: wp.array(dtype=wp.float64),
):
    # lmax <- x.Ax / x.Dx (Rayleigh quotient of D^-1 A in the D inner product), then
    # x <- D^-1 A x / (lmax |x|_D): an eigenvector keeps unit D-norm, so nothing drifts.
    i = wp.tid()
    tiny = wp.float64(1e-300)
    lam = xax[0] / wp.max(xdx[0], tiny)
    if i == 0:
        lmax[0] = lam
    x[i] = (dinv[i] * ax[i]) / wp.max(lam * wp.sqrt(xdx[0]), tiny)


@wp.kernel
def _diag_times(values: wp.array(dtype=wp.mat33d), diag_index: wp.array(dtype=wp.int32), x: wp.array(dtype=wp.vec3d), y: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    y[i] = values[diag_index[i]] * x[i]


@wp.kernel
def _chebyshev_update(
    dinv: wp.array(dtype=wp.mat33d),
    r: wp.array(dtype=wp.vec3d),
    lmax: wp.array(dtype=wp.float64),
    scale_d: wp.float64,
    scale_r: wp.float64,
    d: wp.array(dtype=wp.vec3d),
    x: wp.array(dtype=wp.vec3d),
):
    # d <- scale_d d + (scale_r / lmax) D^-1 r ;  x <- x + d
    i = wp.tid()
    di = scale_d * d[i] + (scale_r / lmax[0]) * (dinv[i] * r[i])
    d[i] = di
    x[i] = x[i] + di


class ChebyshevSmoother:
    """Chebyshev polynomial smoother in D^-1 A on [lmax / ratio, lmax * safety]."""

    name = "chebyshev"

    def __init__(self, n: int, device, diag_index: wp.array, ratio: float = 30.0, safety: float = 1.1, power_iterations: int = 3, first_power_iterations: int = 30):
        self.diag_index = diag_index
        self.ratio, self.safety, self.power_iterations = ratio, safety, power_iterations
        self._pending_iterations = first_power_iterations
        self.dinv = wp.zeros(n, dtype=wp.mat33d, device=device)
        self.lmax = wp.ones(1, dtype=wp.float64, device=device)
        """Estimated largest eigenvalue of D^-1 A (times the safety factor)."""
        rng = np.random.default_rng(0)
        self._x = wp.array(rng.standard_normal((n, 3)), dtype=wp.vec3d, device=device)
        self._ax = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._dx = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._r = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._d = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._xax = wp.zeros(1, dtype=wp.float64, device=device)
        self._xdx = wp.zeros(1, dtype=wp.float64, device=device)
        self._coefficients = {}

    def prepare(self, A) -> None:
        linalg.block_inverse_diagonal(A, self.diag_index, self.dinv)
        # The first matrix gets many power iterations; later ones start from the last estimate's
        # vector (the matrix changes little between Newton iterations), so a few suffice.
        iterations, self._pending_iterations = self._pending_iterations, self.power_iterations
        for _ in range(iterations):
            linalg.matvec(A, self._x, self._ax)
            linalg.dot(self._x, self._ax, self._xax)
            wp.launch(_diag_times, dim=A.nrow, inputs=[A.values, self.diag_index, self._x], outputs=[self._dx], device=A.device)
            linalg.dot(self._x, self._dx, self._xdx)
            wp.launch(_power_step, dim=A.nrow, inputs=[self.dinv, self._ax, self._xax, self._xdx], outputs=[self._x, self.lmax], device=A.device)
        wp.launch(_scale_scalar, dim=1, inputs=[self.safety], outputs=[self.lmax], device=A.device)

    def _schedule(self, sweeps: int):
        """(scale_d, scale_r) per sweep for the interval [1/ratio, 1] times lmax (Saad, alg. 12.1)."""
        if sweeps not in self._coefficients:
            lo = 1.0 / self.ratio
            theta, delta = (1.0 + lo) / 2.0, (1.0 - lo) / 2.0
            sigma = theta / delta
            rho = 1.0 / sigma
            schedule = [(0.0, 1.0 / theta)]
            for _ in range(sweeps - 1):
                rho_new = 1.0 / (2.0 * sigma - rho)
                schedule.append((rho_new * rho, 2.0 * rho_new / delta))
                rho = rho_new
            self._coefficients[sweeps] = schedule
        return self._coefficients[sweeps]

    def smooth(self, A, b, x, sweeps: int) -> None:
        for scale_d, scale_r in self._schedule(sweeps):
            linalg.residual(A, b, x, self._r)
            wp.launch(
                _chebyshev_update,
                dim=A.nrow,
                inputs=[self.dinv, self._r, self.lmax, wp.float64(scale_d), wp.float64(scale_r)],
                outputs=[self._d, x],
                device=A.device,
            )


@wp.kernel
def _scale_scalar(factor: wp.float64, value: wp.array(dtype=wp.float64)):
    value[0] = factor * value[0]


SMOOTHERS = ("jacobi", "damped_jacobi", "gauss_seidel", "chebyshev")


def make_smoother(name: str, model, omega: float = 0.67):
    """`jacobi` is l1-Jacobi (omega ignored: 1); `damped_jacobi` the classic one with omega."""
    n, device = model.node_count, model.device
    if name == "jacobi":
        return JacobiSmoother(n, device, model.diag_index, 1.0, l1=True)
    if name == "damped_jacobi":
        return JacobiSmoother(n, device, model.diag_index, omega, l1=False)
    if name == "gauss_seidel":
        return GaussSeidelSmoother(model.mesh, device, model.diag_index)
    if name == "chebyshev":
        return ChebyshevSmoother(n, device, model.diag_index)
    raise SolverError(f"smoother is {name!r}; allowed: {', '.join(SMOOTHERS)}")
