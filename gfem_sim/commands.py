"""Requests from outside the step (a user, a device, a replay), queued and applied at the next step.

Each is a small immutable record; `Simulation` queues them from any thread, applies them at the
start of its next step, and lists what it applied in that step's `StepReport` (which is what a
session records, so a replay applies the same requests at the same steps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfem_sim.fem.fracture import CutEdges

__all__ = ["Cut", "Export", "Pin", "Release", "Reset", "SetStiffnessEvery", "SetTimeStep", "SetToolMode"]


@dataclass(frozen=True)
class Cut:
    """A cut: `polyline` (k, 3) [m] swept `depth` [m] along the unit `direction` (3,).

    edges: the edges it damages (`fem.fracture.CutEdges`). None in a request: the step finds
    them; in a step report, the ones it damaged; given in a request (a replay), they are applied
    as they are, whatever the surface crosses now."""

    polyline: np.ndarray
    direction: np.ndarray
    depth: float
    edges: CutEdges | None = None


@dataclass(frozen=True)
class Pin:
    """Pin the free nodes within `radius` [m] of `center` [m] (3,) as anchor `anchor_id`; an
    existing anchor of that id and radius is moved instead."""

    anchor_id: int
    center: np.ndarray
    radius: float


@dataclass(frozen=True)
class Release:
    """Release anchor `anchor_id` (None: all anchors)."""

    anchor_id: int | None


@dataclass(frozen=True)
class SetToolMode:
    """"contact" (the tool pushes) or "brush" (it also grabs what it touches)."""

    mode: str


@dataclass(frozen=True)
class Reset:
    """Back to the rest state (no damage, motion or anchors; time and step count 0). Requests
    queued before it are applied first and so undone; the tool keeps its latest pose."""


@dataclass(frozen=True)
class SetTimeStep:
    """The time step from this step on [s] (a real-time driver changed its rate)."""

    dt: float


@dataclass(frozen=True)
class SetStiffnessEvery:
    """Refresh the contact stiffness every `count` steps from this step on."""

    count: int


@dataclass(frozen=True)
class Export:
    """Write the tet mesh and the surface (`Simulation.export`) as they are at the start of the
    step, as `directory`/`stem`.* (the step report holds the paths, or the error)."""

    directory: str
    stem: str
