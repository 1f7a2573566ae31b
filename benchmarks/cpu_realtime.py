"""What the accurate default step costs on the CPU, and what issue 18's changes bought.

    python -m benchmarks.cpu_realtime --resolutions 500,1000,2000 --out docs/results/cpu_realtime.json --png docs/results/cpu_realtime.png

The node's palpation (`gfem bench interactive`'s `palpate`: the block, a 5 mm sphere 3 mm in and
out, dt 20 ms, the local contact model every step), timed step by step in one process (no
middleware), in four configurations of the same accurate preset:

    before       the grid's 50 handles, every kernel launched from Python
    coarsening   the coarsest level capped at a quarter of the unknowns below it (the preset's
                 `coarsening: 4`), launched kernel by kernel
    graph        coarsening and the step replayed as a recorded graph (Warp 1.19's CPU capture)
    default      graph, and the local contact model preconditioned by the step's own V-cycle as
                 its last Newton iteration left it (`LocalContactSolver.reuse_step_preconditioner`)

Each row also carries its accuracy: the wrench's deviation from the converged run of the same
scenario (Newton and MG-PCG to 1e-10), as a fraction of its largest force, max and median.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

import numpy as np

from gfem_app.bench.interactive import REFERENCE, force_errors, run_scenario
import gfem_sim
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.kernels import prepare_kernels

CONFIGS = {  # name: (solver overrides, replay graphs, the local model on the step's V-cycle)
    "before": ({"coarsening": 0.0}, False, False),
    "coarsening": ({}, False, False),
    "graph": ({}, True, False),
    "default": ({}, True, True),
}


def run(resolutions, duration: float = 2.0, log=print) -> list[dict]:
    device = gfem_sim.init("cpu")
    prepare_kernels(device)
    rows = []
    for resolution in resolutions:
        ref = run_scenario("palpate", resolution, device, solver_overrides=REFERENCE, duration=duration)
        for name, (overrides, graph, reuse) in CONFIGS.items():
            LocalContactSolver.reuse_step_preconditioner = reuse
            try:
                r = run_scenario("palpate", resolution, device, solver_overrides=overrides, duration=duration, graph=graph)
            finally:
                LocalContactSolver.reuse_step_preconditioner = True
            local = [s["local_model_ms"] for s in r["timeline"]]
            row = {"resolution": str(resolution), "tet_count": r["tet_count"], "config": name, "graph": r["graph"],
                   "coarsening": overrides.get("coarsening", 4.0), "step_ms_median": r["step_ms_median"],
                   "step_ms_p99": r["step_ms_p99"], "local_model_ms_median": float(np.median(local)),
                   **force_errors(r["timeline"], ref["timeline"])}
            rows.append(row)
            log(f"{resolution:>5} {name:<10} {row['tet_count']:>5} tets: step {row['step_ms_median']:6.1f} ms median "
                f"(local model {row['local_model_ms_median']:5.1f}), wrench error max {row['force_error_max']:.1e}")
    return rows


def markdown(rows) -> str:
    lines = ["| tets | configuration | step median / p99 [ms] | local model [ms] | wrench error max / median |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['tet_count']} | {r['config']} | {r['step_ms_median']:.1f} / {r['step_ms_p99']:.1f} | "
                     f"{r['local_model_ms_median']:.1f} | {r['force_error_max']:.1e} / {r['force_error_median']:.1e} |")
    return "\n".join(lines) + "\n"


def write_png(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name, marker in zip(CONFIGS, "os^D"):
        mine = [r for r in rows if r["config"] == name]
        ax.plot([r["tet_count"] for r in mine], [r["step_ms_median"] for r in mine], marker=marker, label=name)
    ax.axhline(20.0, color="grey", ls=":", lw=0.8, label="50 Hz (real time)")
    ax.set_xlabel("tets (block)")
    ax.set_ylabel("step, median [ms]")
    ax.set_title("accurate default, palpation, 2-core CPU")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolutions", default="500,1000,2000")
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--out", help="JSON rows")
    parser.add_argument("--markdown", help="a markdown table")
    parser.add_argument("--png", help="step time against mesh size")
    args = parser.parse_args(argv)
    rows = run([r.strip() for r in args.resolutions.split(",")], args.duration)
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": "2-core AMD EPYC (Zen 3), idle", "rows": rows}, indent=1))
    if args.markdown:
        Path(args.markdown).write_text(markdown(rows))
    if args.png:
        write_png(rows, args.png)
    print(markdown(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
