"""Permanent dent against indentation depth on the clay `ball` (the ductile material's curve).

    python -m benchmarks.dent --out docs/results/dent_cpu

Each depth is one `gfem run ball --tool sphere --indent D` (press, hold, withdraw, settle; see
`gfem_sim.indentation.indent_schedule`), once with the scene's multigrid and once with the converged
direct Newton solve as the reference. Writes JSON and CSV (depth, dent, plastic tets, volume
change, ms/step per solver) and a PNG of dent vs depth.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time

from gfem_app.cli import run_scene

DEPTHS = [0.00005, 0.0001, 0.0002, 0.0005, 0.001, 0.002, 0.003, 0.004]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="5k")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--depths", default=",".join(str(d) for d in DEPTHS))
    ap.add_argument("--solvers", default="multigrid,direct")
    ap.add_argument("--out", default="dent")
    args = ap.parse_args(argv)
    rows = []
    for solver in args.solvers.split(","):
        for depth in (float(d) for d in args.depths.split(",")):
            t0 = time.perf_counter()
            r = run_scene("ball", steps=args.steps, device=args.device, resolution=args.resolution, solver=solver,
                          tool="sphere", indent=depth, progress=False)
            rows.append({"solver": solver, "indent_m": depth, "dent_depth_m": r["dent_depth_m"], "plastic_tets": r["plastic_tets"],
                         "plastic_strain_max": r["plastic_strain_max"], "volume_change": r["volume_change"],
                         "step_ms_median": r["step_ms_median"], "tet_count": r["tet_count"], "finite": r["finite"]})
            print(f"[dent] {solver} {1e3 * depth:.2f} mm -> dent {1e3 * r['dent_depth_m']:.4f} mm, "
                  f"{r['plastic_tets']} plastic tets ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    with open(f"{args.out}.json", "w") as f:
        json.dump({"scene": "ball", "resolution": args.resolution, "steps": args.steps, "device": args.device, "rows": rows}, f, indent=1)
    with open(f"{args.out}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for solver in args.solvers.split(","):
        sel = [r for r in rows if r["solver"] == solver]
        ax.plot([1e3 * r["indent_m"] for r in sel], [1e3 * r["dent_depth_m"] for r in sel], "o-", label=solver)
    ax.set_xlabel("indentation depth [mm]")
    ax.set_ylabel("permanent dent after withdrawal [mm]")
    ax.set_title(f"clay ball (R 3 cm, {rows[0]['tet_count']} tets), 5 mm sphere tool")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(f"{args.out}.png", dpi=120)
    print(json.dumps({"out": args.out, "rows": len(rows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
