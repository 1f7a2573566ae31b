"""Where the node's step goes: `Simulation.step` with the node's defaults, phase by phase.

    python -m benchmarks.profile_node_step --device cuda --resolution 35k --out node_step.json

The scripted device's `palpate` motion (a 5 mm sphere 3 mm into the `block` scene's top face and
out, over 2 s at the node's dt of 20 ms) drives a `Simulation` built as `gfem_node` builds it
(the scene's solver, preset accurate, contact ramp 0.5 h, contact stiffness refreshed every step). Each phase of
the step is timed with the device synchronised before and after it (so the phases add up to the
step; on `cuda` the synchronisations cost a few microseconds each): the solver's step, the
divergence check, the linear residual, the contact wrench, the local contact model (the haptic
loop's stiffness) and the rest (anchors, tool, surface); within the local model, its assembly
of the step's matrix, the preconditioner's set-up, the warm start, the V-cycles and the rest of
its CG iterations. Steps in contact and out of it are reported apart: out of contact the local
model solves nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from gfem_sim import motions
import gfem_sim
from gfem_sim.kernels import prepare_kernels
from gfem_sim.simulation import device_tool, Simulation

PHASES = ("solve", "check", "residual", "wrench", "local_model")
LOCAL_PHASES = ("assemble", "setup", "warm_start", "vcycles", "solves")


def _timed(phases, name, fn, device, only_within=None, not_within=None):
    """fn, with its time (device synchronised before and after) added to phases[name]; with
    `only_within` / `not_within` (a phase's name), only for calls inside / outside that phase."""
    import warp as wp

    def call(*args, **kwargs):
        inside = lambda phase: phase is not None and (phase + "_running") in phases  # noqa: E731
        if (only_within is not None and not inside(only_within)) or inside(not_within):
            return fn(*args, **kwargs)
        phases[name + "_running"] = True
        wp.synchronize_device(device)
        t = time.perf_counter()
        result = fn(*args, **kwargs)
        wp.synchronize_device(device)
        phases[name] = phases.get(name, 0.0) + 1e3 * (time.perf_counter() - t)
        phases.pop(name + "_running", None)
        return result

    return call


def profile(resolution="35k", device=None, dt=0.02, duration=2.0, newton_iterations=0, warmup=3, log=print):
    dev = gfem_sim.init(device)
    prepare_kernels(dev)
    scene = gfem_sim.load_scene("block", resolution=resolution)
    sim = Simulation(scene, dev, tool=device_tool(scene, "sphere", 0.005, 0.5),
                     solver_overrides={"newton_iterations": newton_iterations or None}, dt=dt)
    phases = {}
    solver = sim.solver
    solver.step = _timed(phases, "solve", solver.step, dev)
    solver.contact_wrench = _timed(phases, "wrench", solver.contact_wrench, dev, not_within="local_model")
    local = sim.local_solver
    local.stiffness = _timed(phases, "local_model", local.stiffness, dev)
    sim._sane = _timed(phases, "check", sim._sane, dev)
    sim._linear_residual = _timed(phases, "residual", sim._linear_residual, dev)
    solver._assemble = _timed(phases, "lm_assemble", solver._assemble, dev, only_within="local_model")
    for name, attr in (("warm_start", "_initial_guesses"), ("solves", "_solves")):
        setattr(local, attr, _timed(phases, "lm_" + name, getattr(local, attr), dev, only_within="local_model"))
    setup = _timed(phases, "lm_setup", local._pcg_setup, dev, only_within="local_model")

    def timed_setup(*args, **kwargs):  # the preconditioner it returns is timed too (not inside it:
        cg, precondition, tol, iterations = setup(*args, **kwargs)  # it may be a graph capture)
        return cg, _timed(phases, "lm_vcycles", precondition, dev, only_within="local_model"), tol, iterations

    local._pcg_setup = timed_setup
    rows = []
    count = int(round(duration / dt))
    for k in range(warmup + count):
        t = (k + 1 - warmup) * dt if k >= warmup else 0.0
        sim.set_tool_pose(motions.position("palpate", t), [0.0, 0.0, 0.0, 1.0])
        phases.clear()
        report = sim.step()
        if k < warmup:
            continue
        info = local.info or {}
        row = {"t": t, "step_ms": report.step_ms, "force_n": float(report.force[2]),
               "in_contact": bool(info.get("active_nodes")),
               "local_model_iterations": int(sum(info.get("iterations", [])) + sum(info.get("torque_iterations", [])))}
        row.update({f"{p}_ms": phases.get(p, 0.0) for p in PHASES})
        row.update({f"local_{p}_ms": phases.get("lm_" + p, 0.0) for p in LOCAL_PHASES})
        row["other_ms"] = report.step_ms - sum(phases.get(p, 0.0) for p in PHASES)
        rows.append(row)

    def summary(selected):
        if not selected:
            return None
        keys = ["step_ms", *(f"{p}_ms" for p in PHASES), "other_ms", "local_model_iterations",
                *(f"local_{p}_ms" for p in LOCAL_PHASES)]
        return {"steps": len(selected), **{k: float(np.median([r[k] for r in selected])) for k in keys},
                "step_ms_p90": float(np.percentile([r["step_ms"] for r in selected], 90))}

    result = {"scene": "block", "tet_count": sim.model.tet_count, "device": device_name(dev), "dt": dt,
              "newton_iterations": getattr(solver, "newton_iterations", None), "grid": solver.hierarchy.grid,
              "graph": bool(getattr(solver, "use_graph", False)),
              "in_contact": summary([r for r in rows if r["in_contact"]]),
              "out_of_contact": summary([r for r in rows if not r["in_contact"]]), "steps": rows}
    for key in ("in_contact", "out_of_contact"):
        s = result[key]
        if s:
            log(f"[gfem] node step {sim.model.tet_count} tets, {key.replace('_', ' ')} ({s['steps']} steps): "
                f"{s['step_ms']:.2f} ms = " + " + ".join(f"{p} {s[p + '_ms']:.2f}" for p in (*PHASES, "other"))
                + f" (local model {s['local_model_iterations']:.0f} iterations: "
                + ", ".join(f"{p} {s['local_' + p + '_ms']:.2f}" for p in LOCAL_PHASES) + "; solves include the V-cycles)")
    return result


def device_name(dev) -> str:
    return dev.name if dev.is_cuda else "cpu"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="35k", help="5k, 35k, 160k or a tet count")
    ap.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    ap.add_argument("--duration", type=float, default=2.0, help="[s] of the palpation (one press and release)")
    ap.add_argument("--newton-iterations", type=int, default=0, help="at most per step (0: the scene's, as the node)")
    ap.add_argument("--out", help="write the JSON here")
    args = ap.parse_args(argv)
    resolution = int(args.resolution) if args.resolution.isdigit() else args.resolution
    result = profile(resolution, args.device, duration=args.duration, newton_iterations=args.newton_iterations,
                     log=lambda m: print(m, file=sys.stderr, flush=True))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps({k: v for k, v in result.items() if k != "steps"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
