"""What rosbag2 Jazzy stores beside the messages: full message definitions and type hashes, the
QoS profiles as YAML, and the bag's metadata.yaml (see writer.py for the sources followed)."""


import functools
import json
from pathlib import Path
import re
import sys

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from rclpy.qos import QoSProfile
import yaml


__all__ = ["METADATA_VERSION", "ROS_DISTRO", "absolute_topic", "dump_yaml", "message_definition", "qos_dict",
           "qos_profiles_yaml", "type_hash"]

ROS_DISTRO = "jazzy"  # the pinned wheels are Jazzy's; rosbag2 stores $ROS_DISTRO
METADATA_VERSION = 9  # rosbag2_storage::BagMetadata::version in Jazzy
_INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE = {9223372036, 854775807}


# -- message definitions ---------------------------------------------------------------------------
# The three patterns and the primitive list are rosbag2's (local_message_definition_source.cpp).
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$")
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_DELIMITER = "=" * 80 + "\n"
# Types the node records but the pinned wheels do not install (tf2_msgs/TFMessage): their .msg
# text and type description (.json, as rosidl generates it) ship with this package.
_SHIPPED = Path(__file__).parent / "definitions"


def _msg_path(type_name: str, ext: str) -> Path:
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise ValueError(f"message type {type_name!r} is not 'pkg/msg/Type'")
    try:
        share = Path(get_package_share_directory(m[1]))
    except (PackageNotFoundError, OSError) as e:  # OSError: AMENT_PREFIX_PATH unset
        # pip installs the ROS wheels' share/ under the environment's prefix without setting
        # AMENT_PREFIX_PATH (DESIGN.md, Dependencies): look there before giving up.
        share = Path(sys.prefix) / "share" / m[1]
        if not (share / "msg").is_dir():
            share = _SHIPPED / m[1]
        if not (share / "msg").is_dir():
            raise ValueError(
                f"no package {m[1]!r} for {type_name!r}: set AMENT_PREFIX_PATH to the prefix holding share/{m[1]}"
            ) from e
    return share / "msg" / f"{m[2]}{ext}"


@functools.lru_cache(maxsize=None)
def _msg_text(type_name: str) -> str:
    path = _msg_path(type_name, ".msg")
    try:
        return path.read_bytes().decode("utf-8")  # bytes as they are: no newline translation
    except FileNotFoundError as e:
        raise ValueError(f"no .msg file for {type_name!r} ({path})") from e


def _dependencies(text: str, package: str) -> set[str]:
    deps = set()
    for name in _FIELD_TYPE.findall(text):
        if name not in _PRIMITIVES:
            deps.add(name if "/" in name else f"{package}/{name}")
    return deps


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full "ros2msg" schema text rosbag2 stores for `type_name`: its .msg text, then every
    nested type once (depth first, dependencies in sorted order), each after a delimiter line
    "====...\\nMSG: pkg/Type" (the name as the field spells it)."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f"message definition of {type_name} nests too deep")
        text = _msg_text(name)
        out = text
        for dep in sorted(_dependencies(text, _TYPE_NAME.match(name)[1])):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _DELIMITER + "MSG: " + dep + "\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """REP-2011 type hash ("RIHS01_<sha256>") as rosbag2 Jazzy stores it in `topic_type_hash`
    (it takes the publishers' hash; this is the same value, from the .json the wheels install).
    "" where unknown, as rosbag2 writes then."""
    try:
        doc = json.loads(_msg_path(type_name, ".json").read_text())
    except (OSError, ValueError):
        return ""
    full = type_name if "/msg/" in type_name else type_name.replace("/", "/msg/", 1)
    return next((h["hash_string"] for h in doc.get("type_hashes", []) if h.get("type_name") == full), "")


# -- QoS and bag metadata as YAML ------------------------------------------------------------------
def _rmw_time(duration) -> dict:
    # rclpy's Duration() (0) means "unspecified"; Fast DDS then applies its default, infinite, and
    # that is what a recorder sees in the publisher's discovered offer.
    ns = duration.nanoseconds or _INFINITE_NS
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _offered(policy, wire_default: str) -> str:
    # A "system_default" policy goes on the wire as Fast DDS's DataWriter default, so that is the
    # offer a recorder discovers (reliable, volatile, automatic).
    name = policy.short_key
    return wire_default if name == "system_default" else name


def qos_dict(qos: QoSProfile) -> dict:
    # Keys and order of convert<rclcpp::QoS>::encode; the names are rmw's (rclpy's short_key).
    return {
        "history": qos.history.short_key,
        "depth": int(qos.depth),
        "reliability": _offered(qos.reliability, "reliable"),
        "durability": _offered(qos.durability, "volatile"),
        "deadline": _rmw_time(qos.deadline),
        "lifespan": _rmw_time(qos.lifespan),
        "liveliness": _offered(qos.liveliness, "automatic"),
        "liveliness_lease_duration": _rmw_time(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles) -> str:
    """`offered_qos_profiles` channel metadata: a YAML list, byte for byte what yaml-cpp's
    `YAML::Dump` gives rosbag2 (block style, two-space indent, no final newline)."""
    items = []
    for qos in profiles:
        lines = []
        for key, value in qos_dict(qos).items():
            if isinstance(value, dict):
                lines.append(f"{key}:")
                lines += [f"  {k}: {v}" for k, v in value.items()]
            else:
                lines.append(f"{key}: {str(value).lower() if isinstance(value, bool) else value}")
        items.append("- " + "\n  ".join(lines))
    return "\n".join(items)


class _YamlCppStyle(yaml.SafeDumper):
    """pyyaml, laid out as yaml-cpp emits rosbag2's metadata: lists indented under their key,
    empty strings as "", null as ~, keys in insertion order."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


_YamlCppStyle.add_representer(
    str, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", s, style='"' if s == "" else None)
)
_YamlCppStyle.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def dump_yaml(doc) -> str:
    return yaml.dump(doc, Dumper=_YamlCppStyle, sort_keys=False, default_flow_style=False, width=1 << 30)


def absolute_topic(topic: str) -> str:
    # Recorded topic names are fully qualified, as ros2 bag record stores them.
    return topic if topic.startswith("/") else "/" + topic
