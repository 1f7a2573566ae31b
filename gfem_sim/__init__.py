"""gfem_sim: the soft-tissue core. Galerkin multigrid + graph-based FEM on NVIDIA Warp.

The library knows no ROS, no CLI and no benchmark (tests/test_layers.py checks its imports).

Data flows one way: mesh -> Model -> (State, Control) -> Solver.step -> State.

    from gfem_sim import load_scene, State, Control, init
    device = init("cpu")
    scene = load_scene("hanging_sphere")
    model = scene.build_model(device)
    solver = scene.make_solver(model)
    s0, s1, control = State(model), State(model), Control(model)
    for _ in range(scene.steps):
        solver.step(s0, s1, control, scene.dt)
        s0, s1 = s1, s0
"""

from gfem_sim import device as _device

_device.configure()  # before any module below declares a Warp kernel

from gfem_sim.device import init  # noqa: E402
from gfem_sim.errors import GfemError, MaterialError, MeshError, SceneError, SolverError  # noqa: E402
from gfem_sim.fem.material import Material  # noqa: E402
from gfem_sim.model import Model, build_model  # noqa: E402
from gfem_sim.scene import Scene, load_scene  # noqa: E402
from gfem_sim.solvers import (SolverDirect, SolverExplicit, SolverGalerkinMG, SolverImplicit, SolverJacobi,  # noqa: E402
                              SolverPCG, make_solver)
from gfem_sim.state import Control, State  # noqa: E402

__all__ = [
    "Control",
    "GfemError",
    "Material",
    "MaterialError",
    "MeshError",
    "Model",
    "Scene",
    "SceneError",
    "SolverDirect",
    "SolverError",
    "SolverExplicit",
    "SolverGalerkinMG",
    "SolverImplicit",
    "SolverJacobi",
    "SolverPCG",
    "State",
    "build_model",
    "init",
    "load_scene",
    "make_solver",
]

__version__ = "0.1.0"
