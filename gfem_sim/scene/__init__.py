"""Scenes: a YAML description of one simulation, read safely and checked field by field.

scene (the `Scene` and `load_scene`), fields (the checks), solver_options (the one table of
`solver:` options), mesh_spec (the `mesh:` block), selectors (regions), safe_yaml (bounded,
data-only YAML). Built-in scene files live in gfem_sim/scenes/.
"""

from gfem_sim.scene.fields import MAX_RESOLUTION, RESOLUTIONS
from gfem_sim.scene.mesh_spec import DATA_PATH_ENV, allowed_mesh_folders
from gfem_sim.scene.safe_yaml import BUILTIN_SCENES, MAX_SCENE_BYTES, builtin_scene_names
from gfem_sim.scene.scene import load_scene, Scene
from gfem_sim.scene.selectors import select_nodes
from gfem_sim.scene.solver_options import solver_from_config

__all__ = ["BUILTIN_SCENES", "DATA_PATH_ENV", "MAX_RESOLUTION", "MAX_SCENE_BYTES", "RESOLUTIONS", "Scene",
           "allowed_mesh_folders", "builtin_scene_names", "load_scene", "select_nodes", "solver_from_config"]
