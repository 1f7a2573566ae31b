"""How faithfully the node's step renders a palpation: contact force over time against the
converged solve, for the solver settings the node can choose.

    python -m benchmarks.palpation --resolution 2000 --out docs/results/palpation_cpu

The scripted device's `palpate` motion (a 5 mm sphere pressed 3 mm into the `block` scene's top
face and out, over 2 s) is stepped at the node's rate (dt = 20 ms) by `gfem_sim.simulation`; the
force on the tool is compared with the converged Newton + direct solve of the same trajectory and
the same contact model. Writes JSON (per configuration: errors, lag, step time), a CSV of the
force curves and a PNG.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time

import numpy as np

from gfem_sim import motions as teleop
import gfem_sim
from gfem_sim.simulation import device_tool, Simulation

CONFIGS = [
    # name, solver overrides, contact smoothing [element sizes]
    ("direct, smoothing 0.05h (reference)", {"name": "direct"}, 0.05),
    ("direct, smoothing 0.5h (reference)", {"name": "direct"}, 0.5),
    ("multigrid 1 Newton, 0.05h", {"newton_iterations": 1}, 0.05),
    ("multigrid 1 Newton, 0.5h", {"newton_iterations": 1}, 0.5),
    ("multigrid 2 Newton, 0.5h (node default)", {"newton_iterations": 2}, 0.5),
]


def palpation(scene, device, overrides, smoothing, dt, duration):
    sim = Simulation(scene, device, tool=device_tool(scene, "sphere", 0.005, smoothing), solver_overrides=overrides, dt=dt)
    sim.local_solver.stiffness = lambda *a, **k: sim.local_model  # forces only: the step is timed
    times, forces, step_ms = [], [], []
    for k in range(int(round(duration / dt))):
        t = (k + 1) * dt
        sim.set_tool_pose(teleop.position("palpate", t), [0.0, 0.0, 0.0, 1.0])
        t0 = time.perf_counter()
        report = sim.step()
        step_ms.append(1e3 * (time.perf_counter() - t0))
        times.append(t)
        forces.append(report.force[2])
    return np.array(times), np.array(forces), float(np.median(step_ms))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="2000")
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default="docs/results/palpation_cpu", help="path prefix for .json, .csv, .png")
    ap.add_argument("--no-reference", action="store_true",
                    help="time the multigrid settings only (the direct reference takes minutes at 35k tets)")
    args = ap.parse_args(argv)

    device = gfem_sim.init(args.device)
    resolution = int(args.resolution) if args.resolution.isdigit() else args.resolution
    scene = gfem_sim.load_scene("block", resolution=resolution)
    curves, rows = {}, []
    for name, overrides, smoothing in CONFIGS:
        if args.no_reference and "reference" in name:
            continue
        print(f"[palpation] {name} ...", file=sys.stderr, flush=True)
        t, f, ms = palpation(scene, device, overrides, smoothing, args.dt, args.duration)
        curves[name] = f
        rows.append({"config": name, "smoothing_h": smoothing, "step_ms_median": ms})
    for row in rows:
        ref = curves.get(f"direct, smoothing {row['smoothing_h']:g}h (reference)")
        if ref is None:
            row["peak_force_n"] = float(curves[row["config"]].max())
            print(f"  {row['config']:42s} peak {row['peak_force_n']:.3f} N, {row['step_ms_median']:.2f} ms/step", file=sys.stderr)
            continue
        f = curves[row["config"]]
        row.update(
            peak_force_n=float(f.max()),
            reference_peak_force_n=float(ref.max()),
            peak_error=float(f.max() / ref.max() - 1.0),
            rms_error=float(np.sqrt(np.mean((f - ref) ** 2)) / ref.max()),
            lag_s=float(t[f.argmax()] - t[ref.argmax()]),
        )
        print(f"  {row['config']:42s} peak {row['peak_force_n']:.3f} N ({100 * row['peak_error']:+.0f} %), "
              f"rms {100 * row['rms_error']:.0f} % of peak, lag {1e3 * row['lag_s']:.0f} ms, {row['step_ms_median']:.1f} ms/step",
              file=sys.stderr)
    result = {"scene": "block", "tet_count": int(scene.mesh.tets.shape[0]), "device": str(device), "dt": args.dt,
              "motion": "palpate 3 mm, 2 s, 5 mm sphere", "configs": rows}
    with open(args.out + ".json", "w") as fh:
        json.dump(result, fh, indent=1)
    with open(args.out + ".csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *curves])
        for k in range(len(t)):
            w.writerow([f"{t[k]:.4f}", *(f"{curves[n][k]:.6g}" for n in curves)])
    _plot(t, curves, args.out + ".png", result)
    print(json.dumps(result))
    return 0


def _plot(t, curves, path, result):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, f in curves.items():
        ax.plot(t, f, "k--" if "reference" in name and "0.05" in name else ("k:" if "reference" in name else "-"), label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force on the tool, z [N]")
    ax.set_title(f"palpation, block {result['tet_count']} tets, dt {1e3 * result['dt']:.0f} ms ({result['device']})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
