"""Haptics: the local contact model a step leaves for the 1 kHz loop (local_model) and how that loop
renders it safely and passively (rendering)."""

from gfem_sim.haptics.rendering import HapticModel, LocalContactModel

__all__ = ["HapticModel", "LocalContactModel"]
