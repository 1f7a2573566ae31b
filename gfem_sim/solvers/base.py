"""The solver contract: `step(state_in, state_out, control, dt)`, after Warp and Newton.

Every time integrator derives from `Solver`. The base owns what all of them share: the material
pass at the start of a step (stress fracture, plastic flow), the element and contact force
evaluation, the wrench on the tools, reaction forces and energies, and the CUDA-graph cache that
replays a whole step on `cuda` (launch overhead dominates at these sizes).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.errors import SolverError
from gfem_sim.fem.attachments import accumulate_attachments
from gfem_sim.fem.contact import accumulate_contact, accumulate_friction, contact_wrench, friction_wrench
from gfem_sim.fem.elasticity import evaluate_elements
from gfem_sim.host_copy import HostCopies
from gfem_sim.state import Control, State

__all__ = ["Solver"]


class Solver:
    """Base of the time integrators; subclasses implement `_step` (and may set `capturable`).

    use_graph: capture `_step` once per (states, control, dt) and replay it: a CUDA graph on
    `cuda`; on `cpu` Warp's (1.19) recorded launch list, replayed in C++ with one Python call and
    one release of the interpreter lock per step instead of one per launch (several hundred).
    On the 2-core CPU that is 1.6x at 1k tets alone and 1.5-2.5x inside the node, where every
    launch's re-taking of the lock queued behind the node's 1 kHz threads (docs/node.md, "Real
    time on the CPU"). Subclasses turn it off where a step needs the host (convergence tests
    on the host, line searches).
    """

    name = "solver"

    def __init__(self, model, use_graph: bool = True):
        self.model = model
        n, device = model.node_count, model.device
        self.f_int = wp.zeros(n, dtype=wp.vec3d, device=device)
        """Internal (elastic + contact) force of the last evaluation [N], (node_count,), vec3d."""
        self.kw = wp.zeros(n, dtype=wp.vec3d, device=device)
        """K w of the last evaluation [N], (node_count,), vec3d (Rayleigh beta damping, eq. 8)."""
        self.energy = wp.zeros(1, dtype=wp.float64, device=device)
        """Energy of the last evaluation [J], (1,), float64."""
        self.host = HostCopies(device)
        """Pinned buffers for the host reads of the wrench and the local contact model."""
        self._zeros = wp.zeros(n, dtype=wp.vec3d, device=device)
        self._no_blocks = wp.zeros(0, dtype=wp.mat33d, device=device)
        self._damage = wp.zeros(model.edge_count, dtype=wp.int32, device=device)  # until a step sets it
        self._dm_inv = model.dm_inv  # the rest shape the elements see (plastic flow changes it per state)
        self.fracture = model.fracture
        self.use_graph = bool(use_graph)
        self.graphs = {}
        """Captured graphs of this solver's current operators (cleared when they change)."""
        self.graphs_pending = set()
        """Graph keys seen once, captured at their next use."""
        self.last_newton_iterations = 0
        self.step_start = wp.zeros(n, dtype=wp.vec3d, device=device)
        """Node positions at the start of the last step with friction [m], (node_count,), vec3d:
        what its friction measured slip from (for the wrench and the local contact model)."""
        self._friction_step = None  # (state_out, dt) of the last step with friction

    # -- the step ------------------------------------------------------------------------------
    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        """Advance state_in by dt [s] into state_out."""
        if not dt > 0.0:
            raise SolverError(f"dt is {dt} s; it must be > 0")
        self.notify_damage(state_in)
        state_out.damage_version = state_in.damage_version  # host-side bookkeeping, outside any graph
        self._friction_step = (state_out, float(dt)) if self.has_friction and control.friction else None
        if not self.use_graph:
            self._step(state_in, state_out, control, dt)
            return
        key = (state_in.positions.ptr, state_out.positions.ptr, id(control), control.tool_count, control.spring_count > 0,
               control.friction, float(dt))
        graph = self.graphs.get(key)
        if graph is None:
            # Warp's default module loading: on drivers >= CUDA 12.3 a module loads when first
            # launched, even mid-capture. force_module_load=True would compile every module the
            # process declares first (with newton imported, hundreds: minutes).
            with wp.ScopedCapture(device=self.model.device) as capture:
                self._step(state_in, state_out, control, dt)
            graph = self.graphs[key] = capture.graph
        wp.capture_launch(graph)
        self._after_replay()

    def _step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        raise NotImplementedError

    #: Whether this solver's steps include the tools' friction (the implicit ones do; a step with
    #: friction copies its start positions into `step_start`).
    has_friction = False

    def friction_reference(self, state: State):
        """(start positions, dt) of the step that produced `state`, if it was this solver's last
        step and had friction: what friction at `state` is measured against; else None."""
        if self._friction_step is not None and self._friction_step[0] is state:
            return self.step_start, self._friction_step[1]
        return None

    def _after_replay(self) -> None:
        """Host bookkeeping a replayed graph skipped."""

    def notify_damage(self, state: State) -> None:
        """Called before each step with its input state: a solver whose operators depend on the
        topology (the multigrid's handles) follows new damage here, outside any graph."""

    # -- shared physics --------------------------------------------------------------------------
    def _carry_state(self, state_in: State, state_out: State) -> None:
        """What a step inherits unchanged before it acts: damage, cut parameters, plastic state."""
        wp.copy(state_out.damage, state_in.damage)
        wp.copy(state_out.cut_parameter, state_in.cut_parameter)
        if state_in.plastic is not None:
            state_out.plastic.assign(state_in.plastic)
        self._use(state_out)

    def _use(self, state: State) -> None:
        """Evaluate elements with `state`'s damage and (plastic) rest shape."""
        self._damage = state.damage
        self._dm_inv = self.model.dm_inv if state.plastic is None else state.plastic.dm_inv

    def _fracture_and_flow(self, positions: wp.array, state_out: State) -> None:
        """Stress fracture (Algorithm 1) and plastic flow at `positions`, written into state_out."""
        if self.fracture is not None:
            self.fracture.apply(positions, state_out.damage, self._dm_inv)
        if self.model.plasticity is not None:
            self.model.plasticity.apply(positions, state_out.plastic, state_out.damage)

    def _contact(self, x, hessian_scale, blocks, control) -> None:
        """Contact energy, force and stiffness of `control`'s tools and springs (anchors, grab) at
        x (linearised there, so their K w term vanishes: w = 0)."""
        model = self.model
        if control is None:
            return
        if control.tool_count:
            wp.launch(
                accumulate_contact,
                dim=model.node_count,
                inputs=[x, self._zeros, model.contact_area, model.fixed, model.diag_index, control.tool_data, control.tool_count,
                        int(self._project), hessian_scale],
                outputs=[self.energy, self.f_int, self.kw, blocks],
                device=model.device,
            )
        if control.spring_count:
            wp.launch(
                accumulate_attachments,
                dim=control.spring_node.shape[0],
                inputs=[x, control.spring_node, control.spring_target, control.spring_stiffness, control.spring_count_device,
                        model.fixed, model.diag_index, hessian_scale],
                outputs=[self.energy, self.f_int, blocks],
                device=model.device,
            )

    def _friction(self, x, step, blocks, control) -> None:
        """Friction potential, force and (dt^2-scaled) stiffness of `control`'s tools at x, for
        the step `step` = (start positions, dt); nothing without friction."""
        if step is None or control is None or not (control.tool_count and control.friction):
            return
        model = self.model
        x_start, dt = step
        wp.launch(
            accumulate_friction,
            dim=model.node_count,
            inputs=[x, x_start, model.contact_area, model.fixed, model.diag_index, control.tool_data, control.tool_count,
                    float(dt), float(dt) * float(dt)],
            outputs=[self.energy, self.f_int, blocks],
            device=model.device,
        )

    #: Whether element Hessians are clamped to SPD in the next evaluation (implicit solvers set it).
    _project = True

    def _evaluate(self, x, w, hessian_scale, blocks, control=None, step=None):
        """Elastic (and, with a control holding tools, contact) energy, force, K w and K blocks;
        with `step` = (start positions, dt), the tools' friction over that step too."""
        model = self.model
        wp.launch(
            evaluate_elements,
            dim=model.tet_count,
            inputs=[x, w, model.tets, self._dm_inv, model.rest_volume, model.mu, model.lam,
                    model.material.model_id, int(self._project), hessian_scale,
                    model.tet_block_index, model.fixed, model.tet_edges, self._damage,
                    model.edge_inv_len2, model.edge_stiffness],
            outputs=[self.energy, self.f_int, self.kw, blocks],
            device=model.device,
        )
        self._contact(x, hessian_scale, blocks, control)
        self._friction(x, step, blocks, control)

    def contact_wrench(self, state: State, control: Control, node_forces: bool = True):
        """Wrench on each tool at `state` [N], [N m]: (force (k, 3), torque (k, 3)) in the world
        frame, torque about each tool's origin, and the contact force on every node (n, 3); with
        node_forces=False None instead of the latter (one host read of 2k vectors, not n).
        Friction is included where `state` is this solver's last step's output (its slip is
        measured over that step: `friction_reference`)."""
        model = self.model
        n = control.tool_count
        k = max(n, 1)
        wrench = wp.zeros(2 * k, dtype=wp.vec3d, device=model.device)  # force of each tool, then torque
        node_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        wp.launch(
            contact_wrench,
            dim=model.node_count,
            inputs=[state.positions, model.contact_area, model.fixed, control.tool_data, control.tool_count],
            outputs=[wrench[:k], wrench[k:], node_force],
            device=model.device,
        )
        step = self.friction_reference(state)
        if step is not None and n and control.friction:
            wp.launch(
                friction_wrench,
                dim=model.node_count,
                inputs=[state.positions, step[0], model.contact_area, model.fixed, control.tool_data, control.tool_count, float(step[1])],
                outputs=[wrench[:k], wrench[k:], node_force],
                device=model.device,
            )
        host = self.host.to_host("wrench", wrench)
        force, torque = host[:n].copy(), host[k:k + n].copy()
        node_force = node_force.numpy() if node_forces else None
        if control.grab is not None and n:  # the brush's springs pull on tool 0: k (x - target)
            grab = control.grab
            pull = grab.stiffness[:, None] * (self.host.to_host("positions", state.positions)[grab.nodes] - grab.targets)
            force[0] += pull.sum(axis=0)
            torque[0] += np.cross(grab.targets - control.tools[0].position, pull).sum(axis=0)
            if node_forces:
                np.add.at(node_force, grab.nodes, -pull)
        return force, torque, node_force

    def reaction_forces(self, state: State) -> np.ndarray:
        """Force the Dirichlet constraints exert on each node [N], (node_count, 3), quasi-statically:
        f_int(x) - m g (inertia of the constrained nodes neglected); zero on free components."""
        self._use(state)
        self.elastic_energy(state.positions)
        f = self.f_int.numpy() - self.model.mass_host[:, None] * self.model.gravity
        f[~self.model.constrained] = 0.0
        return f

    def elastic_energy(self, positions: wp.array, control: Control | None = None, step=None) -> float:
        """Elastic energy [J] of the body at `positions` (plus the contact energy of `control`'s
        tools, and with `step` = (start positions, dt) their friction potential over that step),
        with the damage and rest shape of the state last stepped or used."""
        self.energy.zero_()
        self.f_int.zero_()
        self.kw.zero_()
        self._evaluate(positions, self._zeros, 0.0, self._no_blocks, control=control, step=step)
        return float(self.energy.numpy()[0])

    def energy_terms(self, state: State, control: Control | None = None) -> dict:
        """Kinetic, elastic (+ contact with `control`'s tools) and gravitational potential energy
        [J] of `state` (with its own damage); gravity's is -sum m g.x, zero at the origin."""
        m = self.model.mass_host
        v = state.velocities.numpy()
        self._use(state)
        return {
            "kinetic": 0.5 * float(np.sum(m[:, None] * v * v)),
            "elastic": self.elastic_energy(state.positions, control),
            "gravity": -float(np.sum(m * (state.positions.numpy() @ self.model.gravity))),
        }
