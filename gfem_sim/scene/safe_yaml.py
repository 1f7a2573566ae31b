"""Reading scene YAML safely: data only, bounded in bytes, nodes (aliases expanded) and depth."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
import re

import yaml

from gfem_sim.errors import SceneError


MAX_SCENE_BYTES = 1 << 20
"""Largest scene file read (bytes); a larger one is refused before parsing."""
MAX_YAML_NODES = 20_000
"""Most YAML nodes a scene may hold, with its aliases expanded (a billion-laughs guard); real
scenes hold a few hundred."""
MAX_YAML_DEPTH = 64
"""Deepest YAML nesting a scene may have (real scenes need about 6)."""

def builtin_scene_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("gfem_sim.scenes").iterdir() if p.name.endswith(".yaml"))


BUILTIN_SCENES = builtin_scene_names()


class _YamlLimit(Exception):
    """The document breaks a size limit while it is being composed."""


class _SceneLoader(yaml.SafeLoader):
    """yaml.safe_load, but with YAML 1.2 floats (PyYAML alone reads `1.0e8` as a string), and
    composition stopped as soon as the document has too many nodes or nests too deeply (before
    a large file is parsed to its end or the composer's recursion runs out)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._composed = 0
        self._depth = 0

    def compose_node(self, parent, index):
        self._composed += 1  # alias references count too
        if self._composed > MAX_YAML_NODES:
            raise _YamlLimit(f"more than {MAX_YAML_NODES} YAML nodes")
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _YamlLimit(f"YAML nested more than {MAX_YAML_DEPTH} levels deep")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_SceneLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _check_node_tree(root: yaml.Node, where: str) -> None:
    """SceneError unless the composed document, aliases expanded, nests at most MAX_YAML_DEPTH
    levels and holds at most MAX_YAML_NODES nodes. Shared (aliased) nodes are measured once, so
    a billion-laughs document is refused in time linear in its size, never expanded."""
    measured: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded node count, height)
    active: set[int] = set()

    def measure(node: yaml.Node, depth: int) -> tuple[int, int]:
        key = id(node)
        if key in measured:
            size, height = measured[key]
        elif key in active:
            raise SceneError(f"scene {where}: a YAML alias refers to a node that contains it (recursive alias)")
        else:
            if depth > MAX_YAML_DEPTH:
                raise SceneError(f"scene {where}: YAML nested more than {MAX_YAML_DEPTH} levels deep")
            active.add(key)
            if isinstance(node, yaml.SequenceNode):
                children = node.value
            elif isinstance(node, yaml.MappingNode):
                children = [item for pair in node.value for item in pair]
            else:
                children = []
            size, height = 1, 1
            for child in children:
                child_size, child_height = measure(child, depth + 1)
                size += child_size
                height = max(height, child_height + 1)
                if size > MAX_YAML_NODES:
                    break
            active.discard(key)
            measured[key] = size, height
        if size > MAX_YAML_NODES:
            raise SceneError(f"scene {where}: more than {MAX_YAML_NODES} YAML nodes once aliases are expanded "
                             "(a YAML alias bomb?)")
        if depth + height - 1 > MAX_YAML_DEPTH:
            raise SceneError(f"scene {where}: YAML nested more than {MAX_YAML_DEPTH} levels deep (aliases expanded)")
        return size, height

    measure(root, 1)


def _parse_yaml(raw: bytes, where: str):
    """The data of one YAML document, through `_SceneLoader` (a SafeLoader: no Python objects)."""
    loader = None
    try:
        loader = _SceneLoader(raw)  # the reader already checks the encoding and characters
        node = loader.get_single_node()
        if node is None:
            return None
        _check_node_tree(node, where)
        return loader.construct_document(node)
    except SceneError:
        raise
    except _YamlLimit as exc:
        raise SceneError(f"scene {where}: {exc}") from None
    except yaml.constructor.ConstructorError as exc:
        raise SceneError(f"scene {where} is not valid YAML (only plain data is allowed, no tags building objects): "
                         f"{exc}") from None
    except yaml.YAMLError as exc:
        raise SceneError(f"scene {where} is not valid YAML: {exc}") from None
    except RecursionError:
        raise SceneError(f"scene {where} is not valid YAML: nested more than {MAX_YAML_DEPTH} levels deep") from None
    except Exception as exc:  # a value the safe constructors reject otherwise (e.g. a bad !!timestamp)
        raise SceneError(f"scene {where} is not valid YAML: {type(exc).__name__}: {exc}") from None
    finally:
        if loader is not None:
            loader.dispose()


def read_yaml(name_or_path) -> tuple[dict, Path]:
    path = Path(str(name_or_path))
    where = repr(str(name_or_path))
    if path.suffix in (".yaml", ".yml"):
        try:
            if not path.is_file():
                raise SceneError(f"scene file {str(path)!r} does not exist")
            size = path.stat().st_size
            if size > MAX_SCENE_BYTES:
                raise SceneError(f"scene file {str(path)!r} is {size} bytes; at most {MAX_SCENE_BYTES} are read")
            with open(path, "rb") as f:
                raw = f.read(MAX_SCENE_BYTES + 1)  # the file may have grown since stat
            base = path.resolve().parent
        except (OSError, RuntimeError, ValueError) as exc:
            raise SceneError(f"scene file {str(path)!r} could not be read: {exc}") from None
        if len(raw) > MAX_SCENE_BYTES:
            raise SceneError(f"scene file {str(path)!r} is larger than {MAX_SCENE_BYTES} bytes")
    else:
        if str(name_or_path) not in BUILTIN_SCENES:
            raise SceneError(f"unknown scene {str(name_or_path)!r}; built-in scenes: {', '.join(BUILTIN_SCENES)} (or a .yaml path)")
        res = resources.files("gfem_sim.scenes") / f"{name_or_path}.yaml"
        raw, base = res.read_bytes(), Path(str(res)).parent
    data = _parse_yaml(raw, where)
    if not isinstance(data, dict):
        raise SceneError(f"scene {where} must be a YAML mapping at the top level")
    return data, base
