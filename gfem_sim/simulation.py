"""One interactive session's physics: a scene, a tool driven from outside, cuts, the surface.

This is what the ROS node (and replay) drives; it knows nothing of ROS. Data flows one way:

    set_tool_pose / set_jaw (per instrument) / cut / pin / release / set_tool_mode / request_reset /
    set_time_step / set_stiffness_every / request_export  ->  step()  ->  local_models (one per
    instrument, for its haptic loop), surface(), StepReport, export()

Each step: the queued requests (gfem_sim.commands) are applied in the order they came, so a
replay that queues the recorded ones in their recorded order gets the same state: cuts damage
the edges the swept surface crosses, anchor and mode requests change the attachments, a reset
returns to rest, an export writes the state as it is then. Then every instrument's tools are
placed at its latest pose and jaw angle (backward Euler: the end-of-step pose; gfem_sim/
instruments.py), all in one control, so one step gives every wrench; in brush mode the first
instrument grabs what it touches
(attachments.py), the solver advances the state by dt, and the local contact model for the
haptic loop is refreshed. The visual surface is rebuilt only when the damage changed (its
topology), and evaluated every frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
import threading
import time

import numpy as np
import warp as wp

from gfem_sim.auto import make_scene_solver
from gfem_sim.commands import Cut, Export, Pin, Release, Reset, SetStiffnessEvery, SetTimeStep, SetToolMode
from gfem_sim.errors import GfemError
from gfem_sim.fem.attachments import Attachments, checked_sphere, Springs
from gfem_sim.fem.contact import quaternion_to_matrix, Tool
from gfem_sim.fem.fracture import apply_cut_edges, find_cut_edges, swept_polyline_triangles
from gfem_sim.haptics.local_model import LocalContactSolver
from gfem_sim.haptics.rendering import LocalContactModel
from gfem_sim.host_copy import HostCopies
from gfem_sim.indentation import indentation_tool
from gfem_sim.instruments import combine_wrenches, Instrument
from gfem_sim.linalg import sparse as linalg
from gfem_sim.solvers.multigrid import SolverGalerkinMG
from gfem_sim.state import MAX_TOOLS, State
from gfem_sim.export import export_surface, export_tet_mesh
from gfem_sim.visual import build_visual_surface

__all__ = ["InstrumentStep", "Simulation", "StepReport", "device_tool"]


# The per-step checks reduce on the device and read back two numbers, not the node arrays (one
# fused launch each: linalg.dot twice would cost a second launch and read on every step).
@wp.kernel
def _motion_summary(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), out: wp.array(dtype=wp.float64)):
    """out[0] = max |v_i|^2, out[1] = number of nodes with a non-finite x or v (out zeroed)."""
    i = wp.tid()
    speed2 = wp.dot(v[i], v[i])
    if wp.isfinite(speed2) and wp.isfinite(wp.dot(x[i], x[i])):  # NaN or inf in a component: not finite
        wp.atomic_max(out, 0, speed2)
    else:
        wp.atomic_add(out, 1, wp.float64(1.0))


@wp.kernel
def _squared_norms(r: wp.array(dtype=wp.vec3d), b: wp.array(dtype=wp.vec3d), out: wp.array(dtype=wp.float64)):
    """out[0] = |r|^2, out[1] = |b|^2 (out zeroed)."""
    i = wp.tid()
    wp.atomic_add(out, 0, wp.dot(r[i], r[i]))
    wp.atomic_add(out, 1, wp.dot(b[i], b[i]))


@dataclass
class InstrumentStep:
    """What one instrument did in a step: the pose and jaw angle it used, its wrench."""

    position: np.ndarray
    """[m] (3,), world frame."""
    orientation: np.ndarray
    """Unit quaternion (x, y, z, w)."""
    jaw: float | None
    """Jaw angle [rad] (None: not a grasper)."""
    force: np.ndarray
    """Force on the instrument [N], world frame (all its tools)."""
    torque: np.ndarray
    """Torque on it about its origin [N m], world frame."""


@dataclass
class StepReport:
    """What one step did (host side, for diagnostics)."""

    time: float
    """Simulation time at the end of the step [s]."""
    step_ms: float
    """Wall time of the step including the local contact model [ms]."""
    local_model_ms: float
    damaged_edges: int
    cut_edges: int
    """Edges newly damaged by cuts applied in this step."""
    cut_mismatches: int
    """Edges by which this step's replayed cuts (`Simulation.cut(..., edges=)`) differ from the
    edges they cross on this state (0 when no cut is replayed)."""
    topology_changed: bool
    residual: float
    """Relative residual |b - A dv| / |b| of the last linear solve (0 if b = 0)."""
    finite: bool
    force: np.ndarray
    """Force on the tool [N], world frame."""
    tool_position: np.ndarray = None
    """The tool position this step used [m] (3,)."""
    tool_orientation: np.ndarray = None
    """The tool orientation this step used, unit quaternion (x, y, z, w)."""
    cuts: list = None
    """The `commands.Cut`s applied at the start of this step, with the edges each damaged."""
    commands: list = None
    """The other requests (`commands.Pin`, `Release`, `SetToolMode`, `Reset`, `SetTimeStep`,
    `SetStiffnessEvery`, `Export`) applied at its start."""
    requests: list = None
    """All requests applied at its start, cuts (with their edges) included, in the order applied:
    what a session records, so that a replay applies them in the same order."""
    exports: list = None
    """What each `Export` of this step wrote (`Simulation.export`'s dict) or {"error": why}."""
    reset: bool = False
    """A `Reset` was applied at its start (time and step count restarted)."""
    anchor_events: list = None
    """What the anchor and brush requests of this step did, one line each (for the log)."""
    rolled_back: bool = False
    """The step diverged and was taken again from the last good state (see `Simulation.step`)."""
    recovered: bool = True
    """False: the safer retry diverged too; the body was held at the last good state, at rest."""
    instruments: dict = None
    """name -> `InstrumentStep` of every instrument, in the simulation's order (the first one's
    pose and force are also `tool_position`, `tool_orientation` and `force`)."""


def device_tool(scene, shape: str = "sphere", radius: float = 0.005, smoothing: float = 0.5) -> Tool:
    """The user's tool for `scene`: a rigid `shape` of `radius` [m], its contact stiffness sized by
    the elements h under the middle of the top face (as the indentation set-up), parked 1 cm above.

    smoothing: depth over which the contact stiffness ramps in, in units of h. The static Hertz
    set-up uses 0.05 h; a tool moving every step needs a wider ramp: with 0.05 h one Newton
    iteration per step lags the converged force by ~0.3 s and overshoots it twice on a 2 s
    palpation (block, 2k tets), with 0.5 h and two iterations it follows it within a few
    percent (docs/node.md)."""
    tool = indentation_tool(scene, shape, radius, depth=-0.01)
    return replace(tool, smoothing=tool.smoothing * smoothing / 0.05)


class Simulation:
    """A scene stepped with a tool whose pose is set from outside (a haptic device).

    scene: a loaded `Scene`; device: Warp device; tool: the device's tool (`device_tool`);
    solver_overrides: passed to `Scene.make_solver` (e.g. grid="50/1000/all");
    cut_direction [m] (3,), cut_depth [m]: how a cut polyline is swept into the body;
    stiffness_every: refresh the contact stiffness every k steps (the force every step);
    dt: time step [s] (None: the scene's). A real-time driver sets it to its period.
    max_speed: a step that leaves a node faster than this [m/s] (or non-finite) has diverged:
    tissue under a hand-held tool moves below ~1 m/s, so 50 m/s is an energy blow-up, not motion.
    Below it, while anything moves faster than `energy_check_speed` [m/s], the step's energy is
    checked: backward Euler dissipates, so the total energy (kinetic + elastic + contact +
    gravity) after the step may not exceed the energy before it, taken with the tool and the
    moving clamps already at their new poses (that is the work they did), by more than
    `energy_tolerance` (relative; inexact linear solves are not exactly dissipative). A
    diverging iteration grows the energy ~3x per step, so it is caught while the state it
    started from is still physical.
    anchor_stiffness: spring stiffness of anchors and the brush's grab, as a multiple of E h
    (attachments.py). brush_reach: how far [m] beyond the tool's surface the brush grabs (None:
    the tool's radius).
    instruments: the instruments (gfem_sim.instruments) stepped together, each with its own pose,
    jaw and wrench (None: one, "tool", of `tool`). The first one is "the tool" of the one-tool
    calls (`set_tool_pose` without a name, `local_model`, `tool`, the brush).
    """

    def __init__(self, scene, device, tool: Tool | None = None, solver_overrides: dict | None = None,
                 cut_direction=(0.0, 0.0, -1.0), cut_depth: float = 0.02, stiffness_every: int = 1, dt: float | None = None,
                 max_speed: float = 50.0, energy_check_speed: float = 0.1, energy_tolerance: float = 0.1,
                 anchor_stiffness: float = 100.0, brush_reach: float | None = None, instruments=None):
        self.scene = scene
        self.dt = float(scene.dt if dt is None else dt)
        self.model = scene.build_model(device)
        self.solver = make_scene_solver(scene, self.model, **(solver_overrides or {}))
        self.local_solver = LocalContactSolver(self.solver)
        """Computes the local contact model after each step (haptics/local_model.py)."""
        if instruments is None:
            instruments = [Instrument("tool", "sphere" if tool is None else tool.shape, tool if tool is not None else device_tool(scene))]
        self.instruments = {}
        """name -> Instrument, in the order of their tools in the control."""
        for inst in instruments:
            if inst.name in self.instruments:
                raise GfemError(f"instrument {inst.name!r} is listed twice; instrument names must be unique")
            self.instruments[inst.name] = inst
        if not self.instruments:
            raise GfemError("a simulation needs at least one instrument")
        tool_count = sum(2 if inst.grasper else 1 for inst in self.instruments.values())
        if tool_count > MAX_TOOLS:
            raise GfemError(f"instruments {', '.join(self.instruments)} are {tool_count} rigid tools (a grasper is two); "
                            f"a step holds at most {MAX_TOOLS}")
        self.first = instruments[0].name
        self._tools = {name: inst.tools(inst.position, inst.orientation) for name, inst in self.instruments.items()}
        """name -> the instrument's tools as last stepped (the start of the next step: friction)."""
        self.tool = self._tools[self.first][0]
        """The first instrument's (first) tool as last stepped."""
        self._stepped = {name: (inst.position.copy(), inst.orientation.copy()) for name, inst in self.instruments.items()}
        """name -> (position, quaternion) the instrument was last stepped at (parked at first)."""
        self._jaws = {}  # name -> jaw angle [rad] of a grasper (none: open)
        self.cut_direction = np.asarray(cut_direction, float)
        self.cut_depth = float(cut_depth)
        self.stiffness_every = max(1, int(stiffness_every))
        self.max_speed = float(max_speed)
        self.energy_check_speed = float(energy_check_speed)
        self.energy_tolerance = float(energy_tolerance)
        self._safe = None  # the fallback solver, built at the first divergence
        self._energy_x = None
        self.rollbacks = 0
        self.unrecovered = 0

        self.attachments = Attachments(self.model, anchor_stiffness)
        self.brush_reach = self.tool.radius if brush_reach is None else float(brush_reach)
        if not (np.isfinite(self.brush_reach) and self.brush_reach > 0):
            raise GfemError(f"brush reach is {brush_reach}; it must be a positive length [m]")
        self.tool_mode = "contact"
        self.control = scene.make_control(self.model)
        self._rest = State(self.model)
        self.state, self._next, self._half = State(self.model), State(self.model), State(self.model)
        self._lock = threading.Lock()  # guards the pose and the cut queue (set from other threads)
        self._residual = wp.zeros_like(self.solver.b)
        self._summary = wp.zeros(2, dtype=wp.float64, device=self.model.device)
        self._host = HostCopies(self.model.device)
        self.reset()

    # -- inputs (any thread) -----------------------------------------------------------------
    def instrument(self, name: str | None = None) -> Instrument:
        """The instrument `name` (None: the first); GfemError listing the names if unknown."""
        name = self.first if name is None else name
        inst = self.instruments.get(name)
        if inst is None:
            raise GfemError(f"unknown instrument {name!r}; instruments: {', '.join(self.instruments)}")
        return inst

    def set_tool_pose(self, position, orientation, instrument: str | None = None) -> None:
        """An instrument's pose for the next step (None: the first's): position [m] (3,), unit
        quaternion (x, y, z, w)."""
        name = self.instrument(instrument).name
        p = np.asarray(position, float)
        q = np.asarray(orientation, float)
        quaternion_to_matrix(q)  # raises GfemError on a zero or non-finite quaternion
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise GfemError(f"tool position must be 3 finite numbers, got {p.tolist()}")
        with self._lock:
            self._poses[name] = (p, q / np.linalg.norm(q))

    def set_jaw(self, angle: float, instrument: str | None = None) -> None:
        """A grasper's jaw angle [rad] for the next step (0: closed; see gfem_sim.instruments)."""
        inst = self.instrument(instrument)
        a = inst.check_jaw(angle)
        with self._lock:
            self._jaws[inst.name] = a

    def cut(self, polyline, direction=None, depth: float | None = None, edges=None) -> None:
        """Queue a cut: `polyline` (k, 3) [m] swept `depth` along `direction`, applied next step.

        edges: the `CutEdges` this cut damaged when it was recorded (replay): the step applies
        them instead of the edges it finds, and reports by how many edges the two differ."""
        direction = self.cut_direction if direction is None else np.asarray(direction, float)
        depth = self.cut_depth if depth is None else float(depth)
        swept_polyline_triangles(polyline, direction, depth)  # validate now, in the caller's thread
        with self._lock:
            self._requests.append(Cut(np.asarray(polyline, float), direction, depth, edges))

    def pin(self, anchor_id: int, center, radius: float) -> None:
        """Queue an anchor: pin the free nodes within `radius` [m] of `center` [m] where they are
        at the next step. An existing id with the same radius is moved instead (its nodes follow
        its centre: retraction); with another radius it is replaced."""
        center, radius = checked_sphere(center, radius)  # refused now, in the caller's thread
        with self._lock:
            self._requests.append(Pin(int(anchor_id), center, radius))

    def release(self, anchor_id: int | None = None) -> None:
        """Queue the release of anchor `anchor_id` (None: of all anchors)."""
        with self._lock:
            self._requests.append(Release(anchor_id))

    def set_tool_mode(self, mode: str) -> None:
        """"contact": the tool pushes; "brush": it also grabs the surface it touches and drags it
        along until the mode is set back (each touch in brush mode starts a new grab)."""
        if mode not in ("contact", "brush"):
            raise GfemError(f"tool mode is {mode!r}; allowed: contact, brush")
        with self._lock:
            self._requests.append(SetToolMode(mode))

    def request_reset(self) -> None:
        """Queue a return to the rest state (`commands.Reset`) at the start of the next step."""
        with self._lock:
            self._requests.append(Reset())

    def set_time_step(self, dt: float) -> None:
        """Queue a new time step [s], used from the next step on."""
        if not (np.isfinite(dt) and dt > 0.0):
            raise GfemError(f"time step is {dt}; it must be a positive number of seconds")
        with self._lock:
            self._requests.append(SetTimeStep(float(dt)))

    def set_stiffness_every(self, count: int) -> None:
        """Queue a new contact-stiffness refresh interval [steps], used from the next step on."""
        if int(count) < 1:
            raise GfemError(f"stiffness_every is {count}; it must be at least 1 step")
        with self._lock:
            self._requests.append(SetStiffnessEvery(int(count)))

    def request_export(self, directory, stem: str) -> None:
        """Queue an `export` into `directory` as `stem`.* at the start of the next step; the
        step's report lists what it wrote (or why it could not)."""
        with self._lock:
            self._requests.append(Export(str(directory), str(stem)))

    # -- the step (one thread) ---------------------------------------------------------------
    def reset(self) -> None:
        """Back to the rest state now, dropping queued requests; the tool parked where it was
        set. Between steps of a session use `request_reset`, which a step report lists."""
        with self._lock:
            # Each instrument where it was last stepped; the jaws stay as they were set.
            self._poses = {name: (p.copy(), q.copy()) for name, (p, q) in self._stepped.items()}
            self._requests = []
        self._reset_state()

    def _reset_state(self) -> None:
        self.state.assign(self._rest)
        self._next.assign(self._rest)
        # A new version makes the multigrid re-check the (now empty) damage and undo its splits.
        self.state.damage_version = self._next.damage_version = getattr(self, "_version", 0) + 1
        self._version = self.state.damage_version
        self.attachments.release()
        self.attachments.end_grab()
        self.control.set_springs(Springs.empty())
        self._springs_version = self.attachments.version
        self.time = 0.0
        self.steps = 0
        self.topology_version = 0
        self.visual = build_visual_surface(self.model.mesh)
        self._damaged_seen = 0
        self._stiffness = {name: (np.zeros((3, 3)), np.zeros((3, 3))) for name in self.instruments}
        self.local_models = {name: LocalContactModel(self._stepped[name][0].copy(), np.zeros(3), np.zeros(3), np.zeros((3, 3)),
                                                     np.zeros((3, 3))) for name in self.instruments}
        """name -> the instrument's local contact model for its haptic loop (haptics/rendering.py)."""
        self.local_model = self.local_models[self.first]

    def step(self) -> StepReport:
        t0 = time.perf_counter()
        with self._lock:
            poses, jaws, requests, self._requests = dict(self._poses), dict(self._jaws), self._requests, []
        applied, exports, events = [], [], []
        cut_count = cut_mismatches = 0
        was_reset = refreshed = False
        for r in requests:
            if isinstance(r, Cut):
                count, mismatches, r = self._apply_cut(r)
                cut_count, cut_mismatches = cut_count + count, cut_mismatches + mismatches
            elif isinstance(r, Reset):
                self._reset_state()
                was_reset = True
            elif isinstance(r, SetTimeStep):
                self.dt = r.dt
            elif isinstance(r, SetStiffnessEvery):
                self.stiffness_every = r.count
            elif isinstance(r, Export):
                refreshed |= self._refresh_visual()  # the surface of the damage exported with it
                try:
                    exports.append(self.export(r.directory, r.stem))
                except (OSError, GfemError) as exc:  # a full disk or a bad folder: say so, keep stepping
                    exports.append({"error": f"save failed: {exc}"})
            else:
                events += self._attach_request(r)
            applied.append(r)
        # All instruments' tools in one control, so one step gives every wrench; each starts the
        # step where it was last stepped (friction drags the tissue along the step's motion).
        tools, previous, spans = [], [], {}
        for name, inst in self.instruments.items():
            mine = inst.tools(*poses[name], jaws.get(name))
            spans[name] = list(range(len(tools), len(tools) + len(mine)))
            previous += self._tools[name]
            tools += mine
            self._tools[name] = mine
        self._stepped = poses
        self.tool = self._tools[self.first][0]
        self.control.set_tools(tools, previous=previous)
        events += self._attach()
        solver, rolled_back, recovered = self.solver, False, True
        solver.step(self.state, self._next, self.control, self.dt)
        if not self._sane(solver, self.state, self._next):
            # Diverged: self.state (the input) is still the last good state. Retry from it with the
            # safer solver in two half steps; if that fails too, hold the body there, at rest.
            rolled_back, solver = True, self._safe_solver()
            self.rollbacks += 1
            solver.step(self.state, self._half, self.control, 0.5 * self.dt)
            solver.step(self._half, self._next, self.control, 0.5 * self.dt)
            if not self._sane(solver, self.state, self._next):
                recovered = False
                self.unrecovered += 1
                self._next.assign(self.state)
                self._next.velocities.zero_()
        self.state, self._next = self._next, self.state
        self.steps += 1
        self.time += self.dt

        residual = self._linear_residual(solver)  # before the local model, which reuses A, b and dv
        t1 = time.perf_counter()
        force, torque, _ = self.solver.contact_wrench(self.state, self.control, node_forces=False)
        steps = {}
        for name, span in spans.items():
            p, q = poses[name]
            f, t = combine_wrenches(force[span], torque[span], [tools[k] for k in span], p)
            K, Kt = self._stiffness[name]
            if self.steps % self.stiffness_every == 0 or not np.any(K):
                local = self.local_solver.stiffness(self.state, self.control, self.dt, tool=span, origin=p)
                K, Kt = self._stiffness[name] = (local.stiffness, local.torque_stiffness)
            self.local_models[name] = LocalContactModel(p.copy(), f, t, K, Kt, self.time)
            steps[name] = InstrumentStep(p, q, jaws.get(name) if self.instruments[name].grasper else None, f, t)
        self.local_model = self.local_models[self.first]
        p, q = poses[self.first]
        local_ms = 1e3 * (time.perf_counter() - t1)

        damaged = self.state.damaged_edge_count
        changed = self._refresh_visual() or refreshed or was_reset  # a reset rebuilt the rest surface
        if changed:
            self.topology_version += 1
        cuts = [r for r in applied if isinstance(r, Cut)]
        return StepReport(
            time=self.time, step_ms=1e3 * (time.perf_counter() - t0), local_model_ms=local_ms,
            damaged_edges=damaged, cut_edges=cut_count, cut_mismatches=cut_mismatches, topology_changed=changed,
            residual=residual, finite=bool(np.all(np.isfinite(force))), force=steps[self.first].force,
            tool_position=p, tool_orientation=q, cuts=cuts, commands=[r for r in applied if not isinstance(r, Cut)],
            requests=applied, exports=exports, reset=was_reset,
            anchor_events=events, rolled_back=rolled_back, recovered=recovered, instruments=steps,
        )

    def _refresh_visual(self) -> bool:
        """Rebuild the visual surface if the damage changed since it was built; True if it did."""
        damaged = self.state.damaged_edge_count
        if damaged == self._damaged_seen:
            return False
        self._damaged_seen = damaged
        self.visual = build_visual_surface(self.model.mesh, self.state.damage.numpy() != 0, self.state.cut_parameter.numpy())
        return True

    def _apply_cut(self, c: Cut) -> tuple[int, int, Cut]:
        """Apply a cut: the edges it crosses now or, for a replayed cut, the edges it damaged
        when recorded. Returns (edges newly damaged, edges by which a replayed cut differs from a
        recomputation on this state, the cut with the edges it damaged)."""
        found = find_cut_edges(self.model, self.state, swept_polyline_triangles(c.polyline, c.direction, c.depth))
        mismatches = 0 if c.edges is None else int(np.setxor1d(found.edges, c.edges.edges).size)
        edges = found if c.edges is None else c.edges
        return apply_cut_edges(self.model, self.state, edges), mismatches, replace(c, edges=edges)

    def _attach_request(self, op) -> list[str]:
        """Apply one anchor or mode request. Returns what happened."""
        a, events = self.attachments, []
        if isinstance(op, Pin):
            anchor_id, center, radius = op.anchor_id, op.center, op.radius
            old = a.anchors.get(anchor_id)
            if old is not None and old.radius == radius:
                a.move(anchor_id, center)
                events.append(f"anchor {anchor_id}: moved to {np.round(center, 6).tolist()}")
                return events
            try:
                count = a.pin(anchor_id, center, radius, self.positions())
                events.append(f"anchor {anchor_id}: pinned {count} nodes within {radius} m of {np.round(center, 6).tolist()}")
            except GfemError as exc:
                events.append(f"not pinned: {exc}")
        elif isinstance(op, Release):
            count = a.release(op.anchor_id)
            events.append(f"anchor {'all' if op.anchor_id is None else op.anchor_id}: released {count}")
        elif isinstance(op, SetToolMode) and op.mode != self.tool_mode:
            self.tool_mode = op.mode
            if op.mode == "contact" and a.grab is not None:
                a.end_grab()
                events.append("brush: released")
            events.append(f"tool mode: {op.mode}")
        return events

    def _attach(self) -> list[str]:
        """In brush mode start a grab on touch, and put the springs (targets at the end-of-step
        tool pose) into the control. Returns what happened."""
        a, events = self.attachments, []
        if self.tool_mode == "brush" and a.grab is None:
            count = a.start_grab(self.tool, self.positions(), self.brush_reach)
            if count:
                events.append(f"brush: grabbed {count} nodes")
        # Upload only what changed: a grab's targets move with the tool every step, anchors only
        # when pinned, moved or released.
        if a.grab is not None or a.version != self._springs_version:
            self.control.set_springs(a.springs(self.tool), grab=a.grab_springs(self.tool))
            self._springs_version = a.version
        return events

    def export(self, directory, stem: str = "sculpt", surface_format: str = ".obj") -> dict:
        """Write the current tet mesh (`<stem>.vtu`, meshio: deformed positions, displacement,
        damage, plastic strain) and the watertight visual surface (`<stem><surface_format>`,
        trimesh) into `directory`. The .vtu loads back as a scene mesh (`mesh: {type: file}`):
        the sculpted shape becomes a new scene's rest shape. Returns the paths and whether the
        written surface is watertight."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        positions = self.positions()
        tets, surface = directory / f"{stem}.vtu", directory / f"{stem}{surface_format}"
        plastic = self.state.plastic_strain() if self.state.plastic is not None else None
        export_tet_mesh(tets, self.model.mesh, positions, self.state.damage.numpy() != 0, plastic)
        export_surface(surface, self.visual, positions)
        mesh = self.visual.to_trimesh(positions)
        return {"tet_mesh": str(tets), "surface": str(surface), "watertight": bool(mesh.is_watertight),
                "tets": self.model.tet_count, "triangles": int(len(self.visual.triangles)), "time": self.time}

    def _sane(self, solver, before: State, after: State) -> bool:
        """False if the step before -> after diverged (see the class docstring)."""
        self._summary.zero_()
        wp.launch(_motion_summary, dim=self.model.node_count, inputs=[after.positions, after.velocities], outputs=[self._summary],
                  device=self.model.device)
        speed2, bad = self._host.to_host("summary", self._summary)
        if bad > 0 or not np.isfinite(speed2):
            return False
        speed = float(np.sqrt(speed2))
        if speed > self.max_speed:
            return False
        if speed <= self.energy_check_speed:
            return True
        x, v = after.positions.numpy(), after.velocities.numpy()
        x0 = before.positions.numpy()
        moving = self.model.constrained  # prescribed components move with the clamps' velocity
        x0 = np.where(moving, x0 + self.dt * self.control.fixed_velocity.numpy(), x0)
        e_before = self._energy(solver, x0, before.velocities.numpy())
        e_after = self._energy(solver, x, v)
        return e_after <= e_before + self.energy_tolerance * abs(e_before) + 1e-12

    def _energy(self, solver, x: np.ndarray, v: np.ndarray) -> float:
        """Kinetic + elastic + contact + gravity potential energy [J] at (x, v), tools as set."""
        m = self.model.mass_host
        if self._energy_x is None:
            self._energy_x = wp.zeros(self.model.node_count, dtype=wp.vec3d, device=self.model.device)
        self._energy_x.assign(x)
        kinetic = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
        gravity = -float(np.sum(m * (x @ self.model.gravity)))
        return kinetic + gravity + solver.elastic_energy(self._energy_x, self.control)

    def _safe_solver(self):
        """The paper's multigrid with l1-Jacobi smoothing (never overshoots, see smoothers.py) and
        two more Newton iterations than the scene asks for, with a line search."""
        if self._safe is None:
            grid = getattr(getattr(self.solver, "hierarchy", None), "grid", "50/all")
            newton = getattr(self.solver, "newton_iterations", 1) + 2
            self._safe = SolverGalerkinMG(self.model, grid, "paper", newton_iterations=newton, line_search=True)
        return self._safe

    def _linear_residual(self, s) -> float:
        linalg.residual(s.A, s.b, s.dv, self._residual)
        self._summary.zero_()
        wp.launch(_squared_norms, dim=self.model.node_count, inputs=[self._residual, s.b], outputs=[self._summary], device=self.model.device)
        rr, bb = self._host.to_host("summary", self._summary)
        return float(np.sqrt(rr / bb)) if bb > 0 else 0.0

    # -- outputs -----------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """Node positions [m] (n, 3)."""
        return self.state.positions.numpy()

    def surface(self, positions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The watertight visual surface now: vertices [m] (V, 3) and triangles (T, 3) int32."""
        return self.visual.vertices(self.positions() if positions is None else positions), self.visual.triangles

    def tool_frame_wrench(self, force, torque, instrument: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A world-frame wrench expressed in an instrument's frame (R^T f, R^T t; None: the first's)."""
        R = quaternion_to_matrix(self._stepped[self.instrument(instrument).name][1])
        return R.T @ np.asarray(force, float), R.T @ np.asarray(torque, float)
