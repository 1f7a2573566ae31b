"""The layers import one way: gfem_sim (the library) <- msg_adapters (standalone) <- gfem_ros (the
node) <- gfem_app (the `gfem` command). Every module's imports are read from its source (AST)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("gfem_sim", "msg_adapters", "gfem_ros", "gfem_app")
FORBIDDEN = {
    "gfem_sim": {"gfem_ros", "gfem_app", "msg_adapters", "rclpy", "mcap", "mcap_ros2", "rerun"},
    "msg_adapters": {"gfem_sim", "gfem_ros", "gfem_app"},
    "gfem_ros": {"gfem_app"},
    "gfem_app": set(),
}


def _imports(tree: ast.Module, package_parts: list[str]):
    """(module imported, line, whether at module level) for every import statement."""
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package_parts[:len(package_parts) - node.level + 1] if node.level else []
            names = [".".join(base + ([node.module] if node.module else []))]
        else:
            continue
        for name in names:
            yield name, node.lineno, id(node) in top


def violations(source: str, module: str) -> list[str]:
    """What breaks the layer rules in `source`, the text of project module `module` (dotted)."""
    layer = module.split(".")[0]
    parts = module.split(".")[:-1] if not module.endswith("__init__") else module.split(".")[:-1]
    found = []
    for name, line, at_top in _imports(ast.parse(source), parts):
        root = name.split(".")[0]
        if root in FORBIDDEN[layer]:
            found.append(f"{module}:{line} imports {name} ({layer} must not import {root})")
        elif root in PROJECT and not at_top:
            found.append(f"{module}:{line} imports {name} inside a function (hides an import cycle)")
    return found


def _modules():
    for package in PROJECT:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path, ".".join(path.relative_to(ROOT).with_suffix("").parts)


def test_every_module_imports_only_the_layers_below_it():
    found = [v for path, module in _modules() for v in violations(path.read_text(), module)]
    assert not found, "\n".join(found)


def test_the_check_catches_the_upward_imports_the_old_layout_had():
    # Three of those the layout review found (the library importing its CLI and a bench, the
    # node's session importing the CLI), each once at module level and once hidden in a function.
    cases = {
        "gfem_sim.simulation": "from gfem_app.cli import indentation_tool\n",
        "gfem_sim.auto": "def choose():\n    from gfem_app.bench import tradeoff\n",
        "gfem_ros.recording.session": "def replay():\n    from gfem_app.run import run_scene\n",
        "msg_adapters.mesh": "import gfem_sim\n",
        "gfem_sim.scene.scene": "import rclpy\n",
    }
    for module, source in cases.items():
        assert violations(source, module), module
    # A function-local import of a project module is refused even where the direction is right.
    assert violations("def f():\n    from gfem_sim.state import State\n", "gfem_app.run")
    # Optional heavy dependencies may stay lazy.
    assert not violations("def f():\n    import newton\n    import matplotlib.pyplot as plt\n", "gfem_app.bench.tradeoff")


def test_msg_adapters_relative_imports_stay_inside_the_package():
    assert not violations("from .errors import AdapterError\nfrom . import cdr\n", "msg_adapters.mesh")


def test_the_benches_and_the_library_run_without_ros():
    # The GPU machine has no ROS 2: `python -m gfem_app.bench` and the library must not pull it in.
    import subprocess
    import sys

    code = ("import sys, gfem_sim.simulation, gfem_sim.auto, gfem_app.bench.__main__; "
            "print(sorted(m for m in ('rclpy', 'rerun', 'mcap', 'gfem_ros') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
