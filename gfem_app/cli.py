"""The `gfem` command line: run, bench, demo, replay, play, recover, view (each subcommand's work is its own module).

Progress and Warp's compile messages go to stderr; with --json, stdout carries exactly one JSON
object, so `gfem run cantilever --json | jq .tip_deflection_m` works.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path
import sys
import time

from gfem_app import bench
from gfem_app.demo import print_summary, run_demo
from gfem_app.replay import replay
from gfem_app.run import jsonable, run_scene, summary
from gfem_app.view import to_rerun
from gfem_ros.recording.player import play
from gfem_ros.recording.recover import recover
from gfem_sim import logs
from gfem_sim.errors import GfemError
from gfem_sim.fem.contact import TOOL_SHAPES
from gfem_sim.fem.material import MATERIAL_PRESETS
from gfem_sim.linalg.multigrid import PRESETS
from gfem_sim.solvers.registry import SOLVERS

__all__ = ["main"]


def _add_run(sub):
    p = sub.add_parser("run", help="simulate a scene headless and print a summary")
    p.add_argument("scene", help="built-in scene name or a scene .yaml file")
    p.add_argument("--steps", type=int, help="number of steps (default: the scene's)")
    p.add_argument("--dt", type=float, help="time step [s] (default: the scene's)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (default: cuda if available)")
    p.add_argument("--solver", choices=list(SOLVERS))
    p.add_argument("--grid", help="Galerkin grid, coarse to fine, e.g. 50/all or 50/1000/all")
    p.add_argument("--preset", choices=list(PRESETS), help="multigrid cycle preset")
    p.add_argument("--resolution", help="5k, 35k, 160k or a tet count")
    p.add_argument("--static", action="store_true", help="solve for static equilibrium instead of stepping")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--csv", help="write one row per step (time, damage, probes, tool forces) to this CSV file")
    p.add_argument("--tool", choices=list(TOOL_SHAPES), help="press a tool into the top face (with --indent)")
    p.add_argument("--tool-radius", type=float, default=0.005, help="tool radius [m] (default 0.005)")
    p.add_argument("--indent", type=float, help="indentation depth [m] of --tool")
    p.add_argument("--material", choices=sorted(MATERIAL_PRESETS),
                   help="replace the scene's material by a named one (ductile: clay-like, a dent stays)")
    p.add_argument("--export-surface", help="write the final visual surface (.obj, .ply, .stl)")
    p.add_argument("--export-tets", help="write the final tet mesh with damage (.vtu, .msh, ...)")
    p.add_argument("--record", help="record the run to this MCAP session (gfem view / gfem replay it)")


def _cmd_run(args) -> int:
    resolution = args.resolution
    if resolution is not None and resolution.isdigit():
        resolution = int(resolution)
    sink = sys.stderr if args.json else sys.stdout
    with contextlib.redirect_stdout(sink):  # Warp's compile messages must not mix with the JSON
        result = run_scene(args.scene, steps=args.steps, device=args.device, solver=args.solver, grid=args.grid,
                           preset=args.preset, resolution=resolution, static=args.static, dt=args.dt, csv_path=args.csv,
                           tool=args.tool, tool_radius=args.tool_radius, indent=args.indent,
                           export_surface=args.export_surface, export_tets=args.export_tets, record=args.record,
                           material=args.material)
    if args.json:
        print(json.dumps(jsonable(result)))
    else:
        print(summary(result))
    return 0 if result["finite"] else 3


def _cmd_demo(args) -> int:
    record = None if args.no_record else (args.record or time.strftime("sessions/demo-%Y%m%d-%H%M%S.mcap"))
    if record:
        Path(record).parent.mkdir(parents=True, exist_ok=True)
    result = run_demo(args.duration, args.motion, args.scene, args.resolution, args.device, args.rate, record)
    if args.json:
        print(json.dumps(result))
    else:
        print_summary(result)
        if record:
            print(f"  recorded     {record}")
            print(f"  open it in Rerun:  .venv/bin/gfem view {record}     (or --save out.rrd, then: .venv/bin/rerun out.rrd)")
            print(f"  replay it:         .venv/bin/gfem replay {record}")
    return 0


def _cmd_session(args) -> int:
    if not Path(args.session).exists():
        raise GfemError(f"session {args.session!r} does not exist")
    if args.command == "replay":
        result = replay(args.session, device=args.device, export_dir=args.export_dir)
        ok = result["wrench_max_relative_deviation"] <= args.tolerance and result["topology_reproduced"]
        result["tolerance"], result["reproduced"] = args.tolerance, ok
        if args.json:
            print(json.dumps(result))
        else:
            print(f"replayed {result['steps']} steps of {args.session} on {result['device']}: wrench max deviation "
                  f"{result['wrench_max_deviation_n']:.3g} N ({result['wrench_max_relative_deviation']:.3g} of the largest "
                  f"{result['wrench_max_n']:.3g} N), surface {result['surface_max_deviation_m']:.3g} m over "
                  f"{result['surface_frames']} frames, topology {'reproduced' if result['topology_reproduced'] else 'DIFFERENT'}")
            if result.get("cuts"):
                print(f"  cuts: {result['cuts']}, {result['cuts_with_recorded_edges']} applied as recorded; recomputing them "
                      f"here differs by {result['cut_edges_recomputed_differently']} edges"
                      + ("" if result["cuts_with_recorded_edges"] == result["cuts"] else
                         " (the others were recomputed: the session holds no cut edges for them)"))
            if result.get("resets") or result.get("saves"):
                print(f"  resets: {result['resets']}, saves: {result['saves']}"
                      + (f" (written again into {args.export_dir})" if args.export_dir and result["saves"] else ""))
        return 0 if ok else 1
    if args.command == "recover":
        print(json.dumps(recover(args.session)))
        return 0
    if args.command == "play":
        result = play(args.session, rate=args.rate, restamp=args.restamp)
        print(json.dumps(result))
        return 0

    to_rerun(args.session, rrd_path=args.save, spawn=args.save is None)
    return 0


def main(argv=None) -> int:
    logs.configure()
    parser = argparse.ArgumentParser(prog="gfem", description="Galerkin multigrid + graph-based FEM soft-tissue simulation")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)

    bench.add_parser(sub)
    d = sub.add_parser("demo", help="run gfem_node with the scripted teleop device for a few seconds (ROS 2)")
    d.add_argument("--duration", type=float, default=6.0, help="seconds of scripted motion (default 6)")
    d.add_argument("--motion", default="palpate", help="hold, palpate, drag, cut or tear (default palpate)")
    d.add_argument("--scene", default="block")
    d.add_argument("--resolution", default="2000", help="tets (default 2000; on a 2-core CPU about 500 runs near real time: README, What real time costs)")
    d.add_argument("--device", default="cpu")
    d.add_argument("--rate", type=float, default=50.0, help="simulation rate [Hz] (default 50)")
    d.add_argument("--json", action="store_true", help="print the measurements as one JSON object")
    d.add_argument("--record", help="record the session to this MCAP file (default: sessions/demo-<time>.mcap)")
    d.add_argument("--no-record", action="store_true", help="do not record the session")
    r = sub.add_parser("replay", help="re-simulate a recorded session and compare with the recording")
    r.add_argument("session", help="session .mcap (or rosbag2 folder)")
    r.add_argument("--device", default="cpu")
    r.add_argument("--json", action="store_true")
    r.add_argument("--tolerance", type=float, default=1e-6,
                   help="largest relative wrench deviation accepted (exit 1 above it; default 1e-6)")
    r.add_argument("--export-dir", help="write the session's ~/save exports again into this folder, at the same steps")
    pl = sub.add_parser("play", help="publish a session's input topics with their original timing (ROS 2)")
    pl.add_argument("session")
    pl.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    pl.add_argument("--restamp", action="store_true",
                    help="stamp each message now as it goes out (a node refuses poses older than its max_stamp_age)")
    rc = sub.add_parser("recover", help="complete a recording cut short (summary, footer; a bag's metadata.yaml), in place")
    rc.add_argument("session", help="session .mcap or rosbag2 folder")
    v = sub.add_parser("view", help="show a session in Rerun (or --save it as .rrd)")
    v.add_argument("session")
    v.add_argument("--save", help="write a Rerun .rrd file instead of opening the viewer")
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "demo":
            return _cmd_demo(args)
        if args.command in ("replay", "play", "recover", "view"):
            return _cmd_session(args)
        return bench.main(args)
    except GfemError as exc:
        print(f"gfem: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
