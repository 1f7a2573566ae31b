"""Time the multigrid's coarse solve: the device Cholesky (`linalg/dense_cholesky.py`) against LAPACK.

    python -m benchmarks.dense_cholesky --device cuda --counts 50,100,200 --out docs/results/dense_cholesky_h100.json

For a random SPD matrix of `count` 12x12 blocks (dense pattern, as the coarsest Galerkin level),
the median time of `factor` (each method; on `cuda` also replayed from a CUDA graph) and of
`solve` (each algorithm: substitution, or a product with the inverse `factor` forms; synchronised,
after a warm-up; on `cuda` also from a graph), the factor's and the solution's errors against numpy, and LAPACK's (scipy cho_factor / cho_solve on the host) times
for the same matrix, plus the device-to-host copy the host path needs each Newton iteration.
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np
import scipy.linalg
import warp as wp
import warp.sparse as wps

from gfem_app.bench.common import device_name
from gfem_sim.device import init
from gfem_sim.linalg.dense_cholesky import METHODS, SOLVES, DeviceCholesky
from gfem_sim.linalg.sparse import mat12d, vec12d


def _median_ms(fn, device, repeat: int) -> float:
    fn()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times)


def bench(count: int, device, method: str, solve: str = "substitution", repeat: int = 20) -> dict:
    rng = np.random.default_rng(count)
    m = rng.standard_normal((12 * count, 12 * count))
    dense = m @ m.T + 12 * count * np.eye(12 * count)
    rows, cols = np.divmod(np.arange(count * count), count)
    blocks = np.stack([dense[12 * r:12 * r + 12, 12 * c:12 * c + 12] for r, c in zip(rows, cols)])
    A = wps.bsr_from_triplets(count, count, wp.array(rows, dtype=wp.int32, device=device), wp.array(cols, dtype=wp.int32, device=device),
                              wp.array(blocks, dtype=mat12d, device=device))
    chol = DeviceCholesky(rows, cols, count, device, relative_shift=0.0, method=method, solve=solve)
    b = wp.array(rng.standard_normal((count, 12)), dtype=vec12d, device=device)
    x = wp.zeros(count, dtype=vec12d, device=device)
    factor_ms = _median_ms(lambda: chol.factor(A), device, repeat)
    graph_ms = None
    if wp.get_device(device).is_cuda:  # as the step runs it: inside a CUDA graph (launch overhead gone)
        with wp.ScopedCapture(device=device) as capture:
            chol.factor(A)
        graph_ms = _median_ms(lambda: wp.capture_launch(capture.graph), device, repeat)
    solve_ms = _median_ms(lambda: chol.solve(b, x), device, repeat)
    solve_graph_ms = None
    if wp.get_device(device).is_cuda:
        with wp.ScopedCapture(device=device) as capture:
            chol.solve(b, x)
        solve_graph_ms = _median_ms(lambda: wp.capture_launch(capture.graph), device, repeat)
    reference = np.linalg.solve(dense, b.numpy().ravel())
    solve_error = float(np.abs(x.numpy().ravel() - reference).max() / np.abs(reference).max())
    expected = np.linalg.cholesky(dense)
    error = float(np.abs(chol.L.numpy()[:12 * count, :12 * count] - expected).max() / np.abs(expected).max())
    copy_ms = _median_ms(lambda: A.values.numpy(), device, repeat)
    t0 = time.perf_counter()
    for _ in range(repeat):
        factor = scipy.linalg.cho_factor(dense)
    lapack_factor_ms = 1e3 * (time.perf_counter() - t0) / repeat
    rhs = rng.standard_normal(12 * count)
    t0 = time.perf_counter()
    for _ in range(repeat):
        scipy.linalg.cho_solve(factor, rhs)
    lapack_solve_ms = 1e3 * (time.perf_counter() - t0) / repeat
    return {"count": count, "rows": 12 * count, "device": device_name(device), "method": method, "solve": solve,
            "factor_ms": factor_ms, "factor_graph_ms": graph_ms, "solve_ms": solve_ms, "solve_graph_ms": solve_graph_ms,
            "solve_relative_error": solve_error,
            "factor_relative_error": error, "lapack_factor_ms": lapack_factor_ms, "lapack_solve_ms": lapack_solve_ms,
            "values_to_host_ms": copy_ms}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--counts", default="50,100,200", help="coarse handle counts (12 rows each)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    device = init(args.device)
    rows = []
    for count in (int(c) for c in args.counts.split(",")):
        for method in METHODS:
            for solve in SOLVES:
                rows.append(bench(count, device, method, solve))
                print(json.dumps(rows[-1]), file=sys.stderr)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
