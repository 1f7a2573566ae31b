"""The adapters' error type.

`AdapterError` is a `ValueError`, so callers can catch either. It does not derive from
`gfem_sim.GfemError` on purpose: importing `gfem_sim` loads Warp (about 2 s), and the adapters must
stay cheap to import for recorders, viewers and tests that never touch the simulation.
"""

__all__ = ["AdapterError"]


class AdapterError(ValueError):
    """An array or message handed to an adapter has the wrong shape, type, range or encoding."""
