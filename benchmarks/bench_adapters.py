"""Build + serialize a 50k-triangle surface mesh: msg_adapters' CDR path vs rclpy's object path.

    python -m benchmarks.bench_adapters --out docs/results/bench_adapters_cpu.json

For Mesh, PointCloud2 and Marker (TRIANGLE_LIST) this times, as medians over repeats:
`*_cdr(...)` (checks + bytes, what the node publishes), `*_msg(...)` + `serialize_message`
(rclpy objects), and our decoder on our bytes. Writes JSON to --out and the markdown table
beside it (same name, .md), and prints the table. CPU only; needs no rclpy.init.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import platform
import time

import numpy as np
from rclpy.serialization import serialize_message

import msg_adapters as ma

MESH_TARGET_MS = 5.0


def grid_mesh(side: int = 159) -> tuple[np.ndarray, np.ndarray]:
    """A wavy side x side vertex grid: 25281 vertices, 49928 triangles for side 159."""
    u, v = np.meshgrid(np.linspace(0.0, 0.1, side), np.linspace(0.0, 0.1, side))
    V = np.column_stack([u.ravel(), v.ravel(), 0.005 * np.sin(60.0 * u.ravel()) * np.cos(40.0 * v.ravel())])
    i = np.arange(side - 1)
    a = (i[:, None] * side + i[None, :]).ravel()
    F = np.vstack([np.column_stack([a, a + 1, a + side]), np.column_stack([a + 1, a + side + 1, a + side])])
    return V, F


def median_ms(fn, repeats: int) -> float:
    fn()  # warm caches and imports
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run(repeats: int, object_repeats: int) -> dict:
    V, F = grid_mesh()
    cases = {
        "Mesh": (lambda: ma.mesh_cdr(V, F), lambda: ma.mesh_msg(V, F), ma.mesh_from_cdr),
        "PointCloud2": (
            lambda: ma.pointcloud2_cdr(V, 1.0, "world"),
            lambda: ma.pointcloud2_msg(V, 1.0, "world"),
            ma.pointcloud2_points,
        ),
        "Marker": (
            lambda: ma.marker_cdr(V, F, stamp=1.0, frame_id="world", ns="surface"),
            lambda: ma.marker_msg(V, F, stamp=1.0, frame_id="world", ns="surface"),
            ma.marker_triangles_from_cdr,
        ),
    }
    rows = []
    for name, (ours, objects, decode) in cases.items():
        data, msg = ours(), objects()
        assert len(data) == len(serialize_message(msg)), name
        cdr_ms = median_ms(ours, repeats)
        build_ms = median_ms(objects, object_repeats)
        serialize_ms = median_ms(lambda: serialize_message(msg), object_repeats)
        rclpy_ms = median_ms(lambda: serialize_message(objects()), object_repeats)
        rows.append({
            "message": name,
            "bytes": len(data),
            "cdr_ms": cdr_ms,
            "rclpy_build_ms": build_ms,
            "rclpy_serialize_ms": serialize_ms,
            "rclpy_total_ms": rclpy_ms,
            "speedup": rclpy_ms / cdr_ms,
            "decode_ms": median_ms(lambda: decode(data), repeats),
        })
    mesh_ms = rows[0]["cdr_ms"]
    return {
        "benchmark": "bench_adapters",
        "vertex_count": len(V),
        "triangle_count": len(F),
        "repeats": repeats,
        "object_repeats": object_repeats,
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mesh_target_ms": MESH_TARGET_MS,
        "mesh_target_met": mesh_ms <= MESH_TARGET_MS,
        "results": rows,
    }


def markdown(report: dict) -> str:
    lines = [
        f"{report['triangle_count']} triangles, {report['vertex_count']} vertices; {report['cpu']} "
        f"({report['cpu_count']} cores), Python {report['python']}, numpy {report['numpy']}; "
        f"medians of {report['repeats']} (CDR) / {report['object_repeats']} (rclpy) runs.",
        "",
        "| message | bytes | msg_adapters CDR ms | rclpy build ms | rclpy serialize ms | rclpy total ms | speedup | decode ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        lines.append(
            f"| {r['message']} | {r['bytes']} | {r['cdr_ms']:.2f} | {r['rclpy_build_ms']:.2f} | "
            f"{r['rclpy_serialize_ms']:.2f} | {r['rclpy_total_ms']:.2f} | {r['speedup']:.0f}x | {r['decode_ms']:.2f} |"
        )
    verdict = "met" if report["mesh_target_met"] else "NOT met"
    lines += [
        "",
        "CDR: `mesh_cdr` / `pointcloud2_cdr` / `marker_cdr` (input checks included). rclpy: "
        "`serialize_message(*_msg(...))`; build and serialize are also timed apart. The PointCloud2 "
        "object path already fills `data` from one ndarray copy, so its rclpy column is not a "
        "per-point baseline. Decode: `mesh_from_cdr` / `pointcloud2_points` / `marker_triangles_from_cdr`.",
        "",
        f"Target: Mesh built and serialized in <= {report['mesh_target_ms']:g} ms: {verdict}.",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="JSON path; the markdown table goes beside it (.md)")
    parser.add_argument("--repeats", type=int, default=50, help="runs of each CDR path and decoder")
    parser.add_argument("--object-repeats", type=int, default=7, help="runs of each rclpy object path")
    args = parser.parse_args(argv)
    report = run(args.repeats, args.object_repeats)
    table = markdown(report)
    print(table, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        args.out.with_suffix(".md").write_text(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
