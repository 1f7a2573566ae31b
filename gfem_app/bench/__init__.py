"""`gfem bench ...`: step, wrench, fracture, tradeoff (speed against accuracy, with peers), onestep, interactive,
stability and haptics (a 1 kHz device against the running node)."""

from __future__ import annotations

from gfem_app.bench.common import add_output_arguments, compute_quietly, log, write_outputs
from gfem_app.bench.haptics import add_parser as add_haptics_parser, main as haptics_main
from gfem_app.bench.fracture import bench_fracture, fracture_markdown
from gfem_app.bench.interactive import add_parser as add_interactive_parser, main as interactive_main
from gfem_app.bench.one_step import add_parser as add_one_step_parser, main as one_step_main
from gfem_app.bench.stability import add_parser as add_stability_parser, main as stability_main
from gfem_app.bench.step import bench_step, markdown_table
from gfem_app.bench.tradeoff import add_parser as add_tradeoff_parser, main as tradeoff_main
from gfem_app.bench.wrench import bench_wrench, wrench_markdown


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON / markdown)")
    bsub = p.add_subparsers(dest="bench", required=True)
    w = bsub.add_parser("wrench", help="pose-in to wrench-out latency and rate of the haptic path")
    w.add_argument("--resolution", default="35k")
    w.add_argument("--grid", default="50/all")
    w.add_argument("--preset", default="paper")
    w.add_argument("--device", default=None)
    w.add_argument("--steps", type=int, default=50)
    w.add_argument("--warmup", type=int, default=5)
    w.add_argument("--direct-every", type=int, default=10,
                   help="every N steps in contact also time the direct (host LU) and cold-started local model and compare; 0: never")
    add_output_arguments(w)
    f = bsub.add_parser("fracture", help="step time with fracture off / on with 0, 10, 1000 damaged edges")
    f.add_argument("--cases", default="charpy@28k:50/all,steak@186k:50/1000/all",
                   help="scene@resolution:grid, comma separated")
    f.add_argument("--preset", default="paper")
    f.add_argument("--device", default=None)
    f.add_argument("--steps", type=int, default=50)
    f.add_argument("--warmup", type=int, default=5)
    add_output_arguments(f)
    s = bsub.add_parser("step", help="step time and per-step accuracy of the Galerkin multigrid")
    s.add_argument("--scene", default="hanging_sphere")
    s.add_argument("--resolutions", default="35k,160k")
    s.add_argument("--grids", default="50/all,50/1000/all")
    s.add_argument("--preset", default="paper")
    s.add_argument("--device", default=None)
    s.add_argument("--steps", type=int, default=100)
    s.add_argument("--warmup", type=int, default=5)
    s.add_argument("--direct-max-dof", type=int, default=30_000)
    s.add_argument("--max-reference-dof", type=int, default=10**9, help="skip the converged reference above this size")
    add_output_arguments(s)

    add_stability_parser(bsub)

    add_tradeoff_parser(bsub)

    add_one_step_parser(bsub)
    add_interactive_parser(bsub)
    add_haptics_parser(bsub)




def main(args) -> int:
    if args.bench == "stability":
        return stability_main(args)
    if args.bench == "interactive":
        return interactive_main(args)
    if args.bench == "haptics":
        return haptics_main(args)
    if args.bench == "tradeoff":
        return tradeoff_main(args)
    if args.bench == "onestep":
        return one_step_main(args)
    if args.bench == "wrench":
        rows = compute_quietly(lambda: bench_wrench(args.resolution, args.grid, args.preset, args.device, args.steps,
                                                    args.warmup, log, args.direct_every))
        return write_outputs(args, rows, wrench_markdown(rows))
    if args.bench == "fracture":
        rows = compute_quietly(lambda: bench_fracture(args.cases.split(","), args.preset, args.device, args.steps,
                                                      args.warmup, log))
        return write_outputs(args, rows, fracture_markdown(rows))
    rows = compute_quietly(lambda: bench_step(args.scene, args.resolutions.split(","), args.grids.split(","), args.preset,
                                              args.device, args.steps, args.warmup, args.direct_max_dof, log,
                                              args.max_reference_dof))
    return write_outputs(args, rows, markdown_table(rows))
