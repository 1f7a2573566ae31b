"""`pip install .` alone must give a working install: every third-party module the packages import
is provided by setup.py's install_requires (directly or through their own requirements)."""

import ast
from importlib import metadata
from pathlib import Path
import re
import sys

from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gfem_sim", "gfem_ros", "gfem_app", "msg_adapters")
# newton: the VBD peer of `gfem bench tradeoff`, an extra ("peers"), imported lazily. tf2_msgs: no
# wheel exists; tools/build_tf2_msgs.py builds it (make venv), and the node runs without it.
OPTIONAL = {"newton", "tf2_msgs"}


def _install_requires() -> list[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    value = next(k.value for k in call.keywords if k.arg == "install_requires")
    return [ast.literal_eval(e) for e in value.elts]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[;\s]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _closure(names) -> set[str]:
    """The distributions `names` pull in, their requirements' too (extras and markers ignored)."""
    seen, todo = set(), list(names)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        todo += [_name(r) for r in requires if "extra ==" not in r]
    return seen


def _imported_roots() -> set[str]:
    roots = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    roots |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                    roots.add(node.module.split(".")[0])
    return roots - set(sys.stdlib_module_names) - set(PACKAGES) - OPTIONAL - {"__future__"}


def test_install_requires_provide_every_imported_module():
    provided = _closure(_name(r) for r in _install_requires())
    by_module = metadata.packages_distributions()
    missing = {}
    for module in sorted(_imported_roots()):
        dists = {d.lower().replace("_", "-") for d in by_module.get(module, [])}
        if not dists & provided:
            missing[module] = sorted(dists) or ["(no installed distribution)"]
    assert not missing, f"imported but not installed by `pip install .`: {missing}"


def test_setup_installs_every_package_of_the_layout():
    found = set(find_packages(str(ROOT), include=[f"{p}*" for p in PACKAGES]))
    expected = {".".join(p.relative_to(ROOT).parts[:-1]) for package in PACKAGES for p in (ROOT / package).rglob("__init__.py")}
    assert expected <= found, sorted(expected - found)
    assert "find_packages" in (ROOT / "setup.py").read_text()


def test_ros_comes_from_the_design_cards_jazzy_meta_packages():
    requirements = (ROOT / "requirements.txt").read_text()
    assert "ros-jazzy-rclpy[fastrtps]==7.1.6" in requirements and "ros-jazzy-common-interfaces==5.3.6" in requirements
    assert "ros-jazzy-rclpy[fastrtps]==7.1.6" in _install_requires()
    # ... which resolve to the versions pinned before: the same Jazzy wheels underneath.
    versions = {name: metadata.version(name) for name in ("ros-rclpy", "ros-rmw-fastrtps-cpp", "ros-common-interfaces")}
    assert versions == {"ros-rclpy": "7.1.6", "ros-rmw-fastrtps-cpp": "8.4.3", "ros-common-interfaces": "5.3.6"}
