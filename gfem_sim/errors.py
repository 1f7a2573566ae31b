"""The project's error types: one root (`GfemError`), one subclass per concern.

Every message names the offending field or element and, where there is one, the allowed range,
so a user can fix a scene file or a mesh without reading the code.
"""

__all__ = ["GfemError", "MeshError", "MaterialError", "SceneError", "SolverError"]


class GfemError(Exception):
    """Root of every error raised on purpose by gfem."""


class MeshError(GfemError, ValueError):
    """A tetrahedral or surface mesh is unusable (degenerate element, non-finite vertex, ...)."""


class MaterialError(GfemError, ValueError):
    """A material parameter is outside its physical range."""


class SceneError(GfemError, ValueError):
    """A scene description is missing a field, has the wrong type, or is out of range."""


class SolverError(GfemError, RuntimeError):
    """A solver was misconfigured or could not produce a finite solution."""
