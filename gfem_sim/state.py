"""State (what changes every step) and Control (the inputs of a step), after Warp/Newton.

The caller owns two states and swaps them after each step:
    solver.step(state_0, state_1, control, dt); state_0, state_1 = state_1, state_0
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.fem.attachments import Springs
from gfem_sim.fem.contact import ToolData
from gfem_sim.fem.plasticity import PlasticState

__all__ = ["Control", "State"]


class State:
    """Node positions and velocities of one body."""

    def __init__(self, model, positions: np.ndarray | None = None, velocities: np.ndarray | None = None):
        n = model.node_count
        self.positions = wp.array(
            model.mesh.vertices if positions is None else positions, dtype=wp.vec3d, device=model.device
        )
        """Node positions [m], shape (node_count,), vec3d."""
        self.velocities = wp.array(
            np.zeros((n, 3)) if velocities is None else velocities, dtype=wp.vec3d, device=model.device
        )
        """Node velocities [m/s], shape (node_count,), vec3d."""
        self.damage = wp.zeros(model.edge_count, dtype=wp.int32, device=model.device)
        """1 where a mesh edge is damaged (it never heals), shape (edge_count,), int32."""
        self.cut_parameter = wp.full(model.edge_count, np.nan, dtype=wp.float64, device=model.device)
        """Where a cut crossed each damaged edge, as a fraction from its first node (NaN: midpoint,
        for stress damage), shape (edge_count,), float64. Read by the visual surface."""
        self._tet_count = model.tet_count
        self.plastic = PlasticState(model) if model.plasticity is not None else None
        """The plastic state of each tet (fem/plasticity.py), or None for an elastic material."""
        self.damage_version = 0
        """Bumped by every cut applied to this state (host side), so solvers notice new damage
        without reading the device when no stress fracture can occur."""

    def assign(self, other: "State") -> None:
        wp.copy(self.positions, other.positions)
        wp.copy(self.velocities, other.velocities)
        wp.copy(self.damage, other.damage)
        wp.copy(self.cut_parameter, other.cut_parameter)
        if self.plastic is not None:
            self.plastic.assign(other.plastic)
        self.damage_version = other.damage_version

    @property
    def damaged_edge_count(self) -> int:
        return int(self.damage.numpy().sum())

    def numpy(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.numpy(), self.velocities.numpy()

    def plastic_strain(self) -> np.ndarray:
        """Accumulated equivalent plastic strain of each tet [-] (host copy; zeros if elastic)."""
        return self.plastic.alpha.numpy() if self.plastic is not None else np.zeros(self._tet_count)


MAX_TOOLS = 8
"""Tools a step can hold (a grasper is two): the kernels loop over the ones set only."""


class Control:
    """Inputs of a step that do not come from the state.

    fixed_velocity: velocity imposed on the Dirichlet nodes [m/s], shape (node_count,), vec3d
    (zeros: clamped). Only the entries of fixed nodes are read.
    external_force: force applied to each node besides gravity [N], shape (node_count,), vec3d.
    tools: rigid tools (contact.Tool) at their pose for the END of the step (backward Euler:
    the contact is evaluated where the tool will be); set with `set_tools`, which also takes
    their poses at the START of the step (friction carries sticking nodes along that motion).
    springs: anchor and grab springs (attachments.py) with their end-of-step targets; set with
    `set_springs`. Fixed-size device arrays (capacity: one per node plus the grab's), so a
    captured CUDA graph stays valid while their contents change.
    """

    def __init__(self, model):
        self.fixed_velocity = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        self.external_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        self.tool_data = wp.zeros(MAX_TOOLS, dtype=ToolData, device=model.device)
        self.tool_count = 0
        self.tools = []
        self.friction = False
        """Whether any tool has friction (mu > 0): the step then adds the friction terms."""
        capacity = 2 * model.node_count  # a node may be both anchored and grabbed
        self.spring_node = wp.zeros(capacity, dtype=wp.int32, device=model.device)
        self.spring_target = wp.zeros(capacity, dtype=wp.vec3d, device=model.device)
        self.spring_stiffness = wp.zeros(capacity, dtype=wp.float64, device=model.device)
        self.spring_count_device = wp.zeros(1, dtype=wp.int32, device=model.device)
        self.spring_count = 0
        self.grab: Springs | None = None
        """The springs tool 0 holds (its brush grab), or None: their reaction is part of that
        tool's wrench."""

    def set_springs(self, springs: Springs, grab: Springs | None = None) -> None:
        """The springs of the next step; `grab`: those among them that tool 0 holds."""
        nodes, targets, stiffness = np.asarray(springs.nodes, np.int32), springs.targets, springs.stiffness
        k = int(nodes.shape[0])
        if k > self.spring_node.shape[0]:
            raise ValueError(f"at most {self.spring_node.shape[0]} springs, got {k}")
        if k:
            device = self.spring_node.device
            wp.copy(self.spring_node, wp.array(nodes, dtype=wp.int32, device=device), count=k)
            wp.copy(self.spring_target, wp.array(np.asarray(targets, np.float64), dtype=wp.vec3d, device=device), count=k)
            wp.copy(self.spring_stiffness, wp.array(np.asarray(stiffness, np.float64), dtype=wp.float64, device=device), count=k)
        self.spring_count_device.fill_(k)
        self.spring_count = k
        self.grab = grab if grab is not None and len(grab.nodes) else None

    def set_tools(self, tools, previous=None) -> None:
        """The tools of the next step (at most MAX_TOOLS), with their end-of-step poses;
        `previous`: the same tools at the start of the step (a list as long, None entries or
        None: not moving), whose motion friction carries sticking nodes along."""
        tools = list(tools)
        if len(tools) > MAX_TOOLS:
            raise ValueError(f"at most {MAX_TOOLS} tools, got {len(tools)}")
        previous = [None] * len(tools) if previous is None else list(previous)
        if len(previous) != len(tools):
            raise ValueError(f"previous has {len(previous)} tools, tools {len(tools)}: they must match")
        host = wp.zeros(MAX_TOOLS, dtype=ToolData, device="cpu")
        if tools:
            data = [t.data(start) for t, start in zip(tools, previous)]
            host = wp.array(data + [ToolData()] * (MAX_TOOLS - len(tools)), dtype=ToolData, device="cpu")
        wp.copy(self.tool_data, host)
        self.tool_count = len(tools)
        self.tools = tools
        self.friction = any(t.friction > 0.0 for t in tools)

    def set_fixed_velocity(self, velocity) -> None:
        """One velocity [m/s] (3,) for all Dirichlet nodes, or one per node (node_count, 3)."""
        v = np.broadcast_to(np.asarray(velocity, np.float64), (self.fixed_velocity.shape[0], 3))
        self.fixed_velocity.assign(np.ascontiguousarray(v))
