"""`gfem bench wrench`: pose-in to wrench-out latency and rate of the haptic path, and the local
model's accuracy against the direct solve."""

from __future__ import annotations

from dataclasses import replace
import time

import numpy as np

from gfem_app.bench.common import device_name
from gfem_sim.device import init
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.haptics.rendering import HapticModel
from gfem_sim.indentation import indentation_tool
from gfem_sim.kernels import prepare_kernels
from gfem_sim.scene.scene import load_scene
from gfem_sim.state import Control, State


def bench_wrench(resolution="35k", grid="50/all", preset="paper", device=None, steps=50, warmup=5, log=print, direct_every=10):
    """The haptic path on the block scene: a sphere tool palpating the top face. Per step:
    latency from setting the new tool pose to the wrench being on the host (step + wrench
    readback), and the local model's cost (contact stiffness with its default method, "pcg":
    multigrid-preconditioned CG warm-started from the previous step's solutions), separately;
    plus the 1 kHz model's evaluation time (host, numpy). Every `direct_every` steps (0: never)
    a second solver on the same state times the reference ("direct", the host LU) and pcg
    started cold, and the default's stiffness is compared with the reference's."""
    dev = init(device)
    prepare_kernels(dev)
    scene = load_scene("block", resolution=resolution)
    model = scene.build_model(dev)
    solver = scene.make_solver(model, name="multigrid", grid=grid, preset=preset)
    reference = scene.make_solver(model, name="multigrid", grid=grid, preset=preset) if direct_every else None
    local_solver = LocalContactSolver(solver)
    reference_local = LocalContactSolver(reference) if reference is not None else None
    tool = indentation_tool(scene, "sphere", 0.01, 0.0)
    a, b, control = State(model), State(model), Control(model)
    latency, local_ms, iterations, converged = [], [], [], []
    direct_ms, cold_ms, cold_iterations, errors = [], [], [], []
    haptic = HapticModel()
    for k in range(warmup + steps):
        depth = 0.002 * (0.5 - 0.5 * np.cos(2 * np.pi * k / 50.0))  # palpation, 0 to 2 mm
        t0 = time.perf_counter()
        control.set_tools([replace(tool, position=tool.position - np.array([0.0, 0.0, depth]))])
        solver.step(a, b, control, scene.dt)
        force, torque, _ = solver.contact_wrench(b, control)  # device -> host: waits for the step
        t1 = time.perf_counter()
        local = local_solver.stiffness(b, control, scene.dt)
        t2 = time.perf_counter()
        info = local_solver.info
        haptic.update(local)
        if k >= warmup:
            latency.append(t1 - t0)
            if info["active_nodes"]:  # out of contact nothing is solved: those calls cost ~1 ms
                local_ms.append(t2 - t1)
                iterations.append(sum(info["iterations"]) + sum(info["torque_iterations"]))
                converged.append(bool(info["converged"]))
            if reference is not None and info["active_nodes"] and (k - warmup) % direct_every == 0:
                t = time.perf_counter()
                exact = reference_local.stiffness(b, control, scene.dt, method="direct")
                direct_ms.append(time.perf_counter() - t)
                t = time.perf_counter()
                reference_local.stiffness(b, control, scene.dt, method="pcg", warm_start=False)
                cold_ms.append(time.perf_counter() - t)
                cold_iterations.append(sum(reference_local.info["iterations"]))
                errors.append(float(np.linalg.norm(local.stiffness - exact.stiffness) / max(np.linalg.norm(exact.stiffness), 1e-300)))
        a, b = b, a
    t = time.perf_counter()
    for i in range(1000):
        haptic.force(local.position + np.array([0.0, 0.0, -1e-6 * i]))
    tick = (time.perf_counter() - t) / 1000

    def stat(values, f, scale=1.0):
        return scale * float(f(values)) if values else None

    row = {"scene": "block", "tet_count": model.tet_count, "grid": grid, "preset": preset, "device": device_name(dev),
           "pose_to_wrench_ms_median": 1e3 * float(np.median(latency)), "pose_to_wrench_ms_p90": 1e3 * float(np.percentile(latency, 90)),
           "wrench_rate_hz": 1.0 / float(np.median(latency)),
           "local_model_method": local_solver.method, "local_model_calls_in_contact": len(local_ms),
           "local_model_ms_median": stat(local_ms, np.median, 1e3), "local_model_ms_p90": stat(local_ms, lambda v: np.percentile(v, 90), 1e3),
           "local_model_iterations_median": stat(iterations, np.median), "local_model_iterations_max": stat(iterations, np.max),
           "local_model_converged_fraction": stat(converged, np.mean),
           "local_model_cold_ms_median": stat(cold_ms, np.median, 1e3), "local_model_cold_iterations_median": stat(cold_iterations, np.median),
           "local_model_direct_ms_median": stat(direct_ms, np.median, 1e3),
           "stiffness_error_vs_direct_median": stat(errors, np.median), "stiffness_error_vs_direct_max": stat(errors, np.max),
           "reference_samples": len(errors),
           "haptic_tick_us": 1e6 * tick, "graph": bool(solver.use_graph)}
    log(f"[gfem] block {model.tet_count} tets {grid}: pose->wrench {row['pose_to_wrench_ms_median']:.2f} ms "
        f"({row['wrench_rate_hz']:.0f} Hz), local model ({row['local_model_method']}) {_fmt(row['local_model_ms_median'], '.1f')} ms "
        f"({_fmt(row['local_model_iterations_median'], '.0f')} iterations; cold {_fmt(row['local_model_cold_ms_median'], '.1f')} ms, "
        f"direct {_fmt(row['local_model_direct_ms_median'], '.1f')} ms; error vs direct <= {_fmt(row['stiffness_error_vs_direct_max'], '.1e')}), "
        f"1 kHz tick {row['haptic_tick_us']:.1f} us")
    return [row]




def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)




def wrench_markdown(rows) -> str:
    lines = ["| scene | tets | grid | device | pose->wrench ms (median / p90) | wrench rate Hz | local model ms (method, warm) | "
             "iterations (median / max) | cold pcg ms | direct ms | K error vs direct (median / max) | 1 kHz tick us |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['tet_count']} | {r['grid']} | {r['device']} | {r['pose_to_wrench_ms_median']:.2f} / "
                     f"{r['pose_to_wrench_ms_p90']:.2f} | {r['wrench_rate_hz']:.0f} | {_fmt(r.get('local_model_ms_median'), '.1f')} "
                     f"({r.get('local_model_method', '-')}) | {_fmt(r.get('local_model_iterations_median'), '.0f')} / "
                     f"{_fmt(r.get('local_model_iterations_max'), '.0f')} | {_fmt(r.get('local_model_cold_ms_median'), '.1f')} | "
                     f"{_fmt(r.get('local_model_direct_ms_median'), '.1f')} | {_fmt(r.get('stiffness_error_vs_direct_median'), '.1e')} / "
                     f"{_fmt(r.get('stiffness_error_vs_direct_max'), '.1e')} | {r['haptic_tick_us']:.1f} |")
    return "\n".join(lines)
