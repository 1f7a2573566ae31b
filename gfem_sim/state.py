"""State (what changes every step) and Control (the inputs of a step), after Warp/Newton.

The caller owns two states and swaps them after each step:
    solver.step(state_0, state_1, control, dt); state_0, state_1 = state_1, state_0
"""

from __future__ import annotations

import numpy as np
import warp as wp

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

    def assign(self, other: "State") -> None:
        wp.copy(self.positions, other.positions)
        wp.copy(self.velocities, other.velocities)

    def numpy(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.numpy(), self.velocities.numpy()


class Control:
    """Inputs of a step that do not come from the state.

    fixed_velocity: velocity imposed on the Dirichlet nodes [m/s], shape (node_count,), vec3d
    (zeros: clamped). Only the entries of fixed nodes are read.
    external_force: force applied to each node besides gravity [N], shape (node_count,), vec3d.
    """

    def __init__(self, model):
        self.fixed_velocity = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)
        self.external_force = wp.zeros(model.node_count, dtype=wp.vec3d, device=model.device)

    def set_fixed_velocity(self, velocity) -> None:
        """One velocity [m/s] (3,) for all Dirichlet nodes, or one per node (node_count, 3)."""
        v = np.broadcast_to(np.asarray(velocity, np.float64), (self.fixed_velocity.shape[0], 3))
        self.fixed_velocity.assign(np.ascontiguousarray(v))
