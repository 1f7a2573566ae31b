"""What a crack costs the multigrid's handles: the full reassignment (`hierarchy.rebuild_for_damage`)
against the incremental one (`linalg.reassignment.HandleReassignment`), as a crack grows.

    python -m benchmarks.reassignment --scenes charpy:5k,charpy:35k,charpy:160k,steak:160k --out docs/results/reassignment_cpu.json

A crack runs across each body's middle in `--increments` equal steps (the edges crossing a plane
a third of an edge off the middle layer of nodes, over a growing part of its height), as a tear
or a cut grows. Each increment is timed both ways, on the host (where both run), and the two
hierarchies are compared array for array (`same`: the accuracy of this speed figure). Also
timed: building the multigrid's device data for the new hierarchy (`multigrid_setup_ms`), the
other host cost of a crack that the incremental reassignment does not remove.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def crack_plane(mesh) -> float:
    """x of the crack's plane: a third of an edge off the middle layer of nodes (no node on it)."""
    X, e = mesh.vertices, mesh.edges
    return X[:, 0].mean() + 0.3 * np.median(np.linalg.norm(X[e[:, 1]] - X[e[:, 0]], axis=1))


def crack(mesh, fraction: float) -> np.ndarray:
    """Damage mask of a crack across `crack_plane` over the lowest `fraction` of the body in y."""
    X, e = mesh.vertices, mesh.edges
    plane = crack_plane(mesh)
    crosses = (X[e[:, 0], 0] - plane) * (X[e[:, 1], 0] - plane) < 0
    return crosses & (X[e[:, 0], 1] < X[:, 1].min() + fraction * np.ptp(X[:, 1]))


def crack_increments(mesh, count: int) -> list[np.ndarray]:
    """The crack growing across the body in `count` equal increments."""
    return [crack(mesh, (k + 1) / count * 1.001) for k in range(count)]


def same_hierarchy(a, b) -> bool:
    from gfem_sim.linalg.hierarchy import CoarseLevel

    return a.handle_counts == b.handle_counts and all(
        np.array_equal(np.asarray(getattr(x, f)), np.asarray(getattr(y, f)))
        for x, y in zip(a.levels, b.levels) for f in CoarseLevel.__dataclass_fields__)


def bench_scene(name: str, resolution: str, increments: int, log) -> dict:
    import gfem_sim
    from gfem_sim.linalg.hierarchy import rebuild_for_damage
    from gfem_sim.linalg.reassignment import HandleReassignment
    from gfem_sim.scene.scene import load_scene

    scene = load_scene(name, resolution=resolution)
    model = scene.build_model(gfem_sim.init("cpu"))
    solver = scene.make_solver(model)
    base, mesh = solver.base_hierarchy, model.mesh
    t = time.perf_counter()
    inc = HandleReassignment(base, mesh, model.fixed_mask, model.pattern)
    setup_ms = 1e3 * (time.perf_counter() - t)
    rows = []
    for k, damaged in enumerate(crack_increments(mesh, increments)):
        t = time.perf_counter()
        fast = inc.update(damaged)
        t1 = time.perf_counter()
        full = rebuild_for_damage(base, mesh, model.fixed_mask, model.pattern, damaged)
        t2 = time.perf_counter()
        solver.hierarchy = fast
        solver._linear_solver(model)
        t3 = time.perf_counter()
        rows.append({"increment": k + 1, "damaged_edges": int(damaged.sum()), "handles": fast.handle_counts,
                     "full_ms": 1e3 * (t2 - t1), "incremental_ms": 1e3 * (t1 - t), "same": same_hierarchy(fast, full),
                     "distances_recomputed": inc.last_recomputed, "nodes_regrouped": inc.last_regrouped,
                     "multigrid_setup_ms": 1e3 * (t3 - t2)})
        log(f"  {name} {resolution} +{k + 1}: full {rows[-1]['full_ms']:.1f} ms, incremental {rows[-1]['incremental_ms']:.1f} ms "
            f"(same: {rows[-1]['same']}), multigrid setup {rows[-1]['multigrid_setup_ms']:.1f} ms")
    med = lambda key: float(np.median([r[key] for r in rows]))  # noqa: E731
    return {"scene": name, "resolution": resolution, "tets": int(mesh.tets.shape[0]), "nodes": int(mesh.node_count),
            "grid": base.grid, "handles": base.handle_counts, "tracker_setup_ms": setup_ms,
            "full_ms_median": med("full_ms"), "incremental_ms_median": med("incremental_ms"),
            "multigrid_setup_ms_median": med("multigrid_setup_ms"), "all_same": all(r["same"] for r in rows), "increments": rows}


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", default="charpy:5k,charpy:35k,charpy:160k,steak:160k", help="scene:resolution, comma-separated")
    parser.add_argument("--increments", type=int, default=8)
    parser.add_argument("--out", default=None, help="JSON file")
    args = parser.parse_args(argv)
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    results = []
    for item in args.scenes.split(","):
        name, _, resolution = item.partition(":")
        results.append(bench_scene(name, resolution or "5k", args.increments, log))
        r = results[-1]
        print(f"{name} {r['tets']} tets: full {r['full_ms_median']:.1f} ms, incremental {r['incremental_ms_median']:.1f} ms "
              f"(median of {args.increments}; same hierarchy every time: {r['all_same']}); multigrid setup {r['multigrid_setup_ms_median']:.1f} ms")
    out = {"cpu": _cpu_name(), "cores": os.cpu_count(), "results": results}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return 0 if all(r["all_same"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
