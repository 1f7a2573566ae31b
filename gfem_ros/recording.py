"""Session recording: MCAP files as `ros2 bag record` (rosbag2 Jazzy, mcap storage plugin) writes
them, and readers that also take a file cut short by SIGKILL or a full disk.

    with McapRecorder("session.mcap") as rec:            # or layout="rosbag2": a bag folder
        rec.add_topic("/tool/measured_cp", "geometry_msgs/msg/PoseStamped", POSE_QOS)
        rec.write("/tool/measured_cp", cdr_bytes, time.time_ns())
    for topic, type_name, log_time_ns, data in read_messages("session.mcap"): ...

What rosbag2 Jazzy (0.26.x) writes, from its source (ros2/rosbag2, branch jazzy):
- rosbag2_storage_mcap/src/mcap_storage.cpp: header profile "ros2" (`McapWriterOptions("ros2")`),
  no chunk CRCs, no compression, libmcap's default 768 KiB chunks; one schema per type (name
  "pkg/msg/Type", encoding "ros2msg", the full definition text); one channel per topic (message
  encoding "cdr", metadata `offered_qos_profiles` and `topic_type_hash`); message log time = receive
  time, publish time = send time, sequence 0; a Metadata record "rosbag2" whose
  `serialized_metadata` is the bag metadata as YAML (rosbag2 writes one when the bag opens and one
  on close, and its reader keeps the last; only the closing one is written here, since Rerun warns
  about the duplicate key and the opening one holds nothing).
- rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp: the
  definition text (`message_definition` below follows it line by line).
- rosbag2_storage/src/rosbag2_storage/qos.cpp and include/rosbag2_storage/yaml.hpp: the QoS YAML
  (format version 9: policy names, not numbers) and metadata.yaml.
Deliberate differences: the library string names this writer (`library=ROSBAG2_LIBRARY` gives
rosbag2's); chunks carry CRCs (they let a reader reject a torn chunk); `history`/`depth` are the
publisher's real ones, where `ros2 bag record` writes `unknown`/0 because DDS discovery does not
carry them (rosbag2's player ignores both: `Rosbag2QoS::default_history`).

Durability on a crash: mcap's Writer closes a chunk only when it outgrows `chunk_size`; mcap 1.6's
public `Writer.flush()` closes the open chunk and flushes the stream, so the writer thread calls it
once the oldest unflushed message is `chunk_seconds` old. Everything flushed is in the kernel's page
cache, which SIGKILL does not lose (no fsync: a power cut can still lose the tail). Readers here
stop cleanly at the first incomplete record.
"""

from __future__ import annotations

import collections
import errno as errno_codes
import functools
import json
import os
import re
import struct
import sys
import threading
import time
from pathlib import Path

import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer
from rclpy.qos import QoSProfile

__all__ = [
    "LIBRARY",
    "ROSBAG2_LIBRARY",
    "McapRecorder",
    "RecordingError",
    "message_definition",
    "qos_profiles_yaml",
    "read_messages",
    "read_metadata",
    "summary",
    "type_hash",
]

LIBRARY = f"gfem recorder ({LIBRARY_IDENTIFIER})"
ROSBAG2_LIBRARY = "libmcap 1.3.0"  # rosbag2 Jazzy vendors mcap C++ v1.3.0 (mcap_vendor/CMakeLists.txt)
ROS_DISTRO = "jazzy"  # the pinned wheels are Jazzy's; rosbag2 stores $ROS_DISTRO
METADATA_VERSION = 9  # rosbag2_storage::BagMetadata::version in Jazzy
DEFAULT_CHUNK_SIZE = 768 * 1024  # mcap::DefaultChunkSize, what rosbag2 uses unless configured
_INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE = {9223372036, 854775807}
_NEVER_NS = 2**63 - 1  # rosbag2's starting_time of a bag with no message (time_point::max)
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_COMPRESSION = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}


class RecordingError(OSError):
    """Writing the recording failed (disk full, I/O error). The recorder is finished: the file
    reads back up to its last complete chunk. `filename` is the file that failed."""


# -- message definitions ---------------------------------------------------------------------------
# The three patterns and the primitive list are rosbag2's (local_message_definition_source.cpp).
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$")
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_DELIMITER = "=" * 80 + "\n"


def _msg_path(type_name: str, ext: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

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


def _qos_dict(qos: QoSProfile) -> dict:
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
        for key, value in _qos_dict(qos).items():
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


def _dump_yaml(doc) -> str:
    return yaml.dump(doc, Dumper=_YamlCppStyle, sort_keys=False, default_flow_style=False, width=1 << 30)


# -- writer ----------------------------------------------------------------------------------------
def _open_output(path: Path):
    """The binary stream the MCAP goes to (a seam for the tests' full-disk file)."""
    return open(path, "wb")


def _absolute(topic: str) -> str:
    # Recorded topic names are fully qualified, as ros2 bag record stores them.
    return topic if topic.startswith("/") else "/" + topic


class McapRecorder:
    """One MCAP recording; `write` is thread-safe and does no I/O.

    `write` queues the message; a writer thread hands it to mcap and flushes the open chunk to the
    file once its oldest message is `chunk_seconds` old (or the chunk reaches `chunk_size` bytes),
    so the node's loops never wait on the disk. An I/O error there (ENOSPC, ...) ends the recording
    and is raised as `RecordingError` by the next `write`, `flush` or `close`. If the disk cannot
    keep up, messages beyond `max_queue_bytes` are dropped and counted in `dropped` (as rosbag2's
    message cache does) rather than growing memory without bound.

    layout "file": `path` is the .mcap file. layout "rosbag2": `path` is a new bag folder holding
    `<name>_0.mcap` and, after `close()`, `metadata.yaml`, as `ros2 bag record -s mcap -o path` makes.
    """

    def __init__(
        self,
        path,
        layout: str = "file",
        chunk_seconds: float = 1.0,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "none",
        library: str = LIBRARY,
        max_queue_bytes: int = 256 * 1024 * 1024,
    ):
        if layout not in ("file", "rosbag2"):
            raise ValueError(f"layout must be 'file' or 'rosbag2', not {layout!r}")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, not {compression!r}")
        if not chunk_seconds > 0:
            raise ValueError(f"chunk_seconds must be > 0, got {chunk_seconds}")
        self.path = Path(path)
        self.layout = layout
        self.chunk_seconds = float(chunk_seconds)
        self.max_queue_bytes = int(max_queue_bytes)
        if layout == "rosbag2":
            if self.path.exists():  # rosbag2 refuses an existing output folder too
                raise FileExistsError(errno_codes.EEXIST, "bag folder already exists", str(self.path))
            self.file = self.path / f"{self.path.name}_0.mcap"
        else:
            if self.path.is_file():  # never overwrite a session; devices (/dev/full) are fine
                raise FileExistsError(errno_codes.EEXIST, "recording already exists", str(self.path))
            self.file = self.path
        self._topics: dict[str, dict] = {}  # topic -> topic_metadata, as rosbag2 keeps it
        self._counts: collections.Counter = collections.Counter()
        self._start_ns = self._end_ns = None
        self._lock = threading.Condition()
        self._close_lock = threading.Lock()
        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self._flush_wanted = 0  # flush() generations requested / done
        self._flush_done = 0
        self._closing = False
        self._closed = False
        self._error: RecordingError | None = None
        self._error_reported = False
        self.dropped = 0
        self.message_count = 0
        self._stream = None
        try:
            if layout == "rosbag2":
                self.path.mkdir(parents=True)
            self._stream = _open_output(self.file)
            self._writer = Writer(
                self._stream, chunk_size=int(chunk_size), compression=_COMPRESSION[compression]
            )
            self._writer.start(profile="ros2", library=library)
            self._stream.flush()
        except OSError as e:
            self._release()
            raise self._recording_error(e) from e
        self._thread = threading.Thread(target=self._run, name="gfem-recorder", daemon=True)
        self._thread.start()

    # -- public API ----------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, qos) -> None:
        """Declare a topic before writing to it; `qos` is the publisher's QoSProfile (or a depth)."""
        topic = _absolute(topic)
        qos = QoSProfile(depth=qos) if isinstance(qos, int) else qos
        full_type = type_name if "/msg/" in type_name else type_name.replace("/", "/msg/", 1)
        with self._lock:
            known = self._topics.get(topic)
            if known is not None:
                if known["type"] != full_type:
                    raise ValueError(f"topic {topic} is already recorded as {known['type']}, not {full_type}")
                return
        meta = {
            "name": topic,
            "type": full_type,
            "serialization_format": "cdr",
            "offered_qos_profiles": [_qos_dict(qos)],
            "type_description_hash": type_hash(full_type),
        }
        schema = message_definition(full_type).encode("utf-8")  # raises before anything is queued
        channel_meta = {
            "offered_qos_profiles": qos_profiles_yaml([qos]),
            "topic_type_hash": meta["type_description_hash"],
        }
        with self._lock:
            self._check_usable()
            if topic in self._topics:
                return
            self._topics[topic] = meta
            self._queue.append(("topic", topic, full_type, schema, channel_meta))
            self._lock.notify()

    def add_metadata(self, name: str, data: dict) -> None:
        """A Metadata record (name, str -> str), e.g. the node's parameters; written and flushed at
        once, so even a recording killed early keeps it. `read_metadata` reads it back."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f"metadata {name!r}: keys and values must be str")
        with self._lock:
            self._check_usable()
            self._queue.append(("metadata", str(name), dict(data)))
            self._lock.notify()

    def write(self, topic: str, data, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Queue one serialized (CDR) message; log time = receive time [ns since the epoch]."""
        topic = _absolute(topic)
        size = len(data)
        with self._lock:
            self._check_usable()
            if topic not in self._topics:
                raise ValueError(f"topic {topic} was not added: call add_topic first")
            if self._queued_bytes + size > self.max_queue_bytes:
                self.dropped += 1
                return
            log_time_ns = int(log_time_ns)
            self._queue.append(
                ("msg", topic, log_time_ns, log_time_ns if publish_time_ns is None else int(publish_time_ns), bytes(data))
            )
            self._queued_bytes += size
            if len(self._queue) == 1:
                self._lock.notify()

    def flush(self) -> None:
        """Write everything queued and close the open chunk now; returns once it is in the file."""
        with self._lock:
            self._check_usable()
            self._flush_wanted += 1
            wanted = self._flush_wanted
            self._lock.notify()
            while self._flush_done < wanted and self._error is None:
                self._lock.wait()
            self._check_usable()

    def close(self) -> None:
        """Write the queue, the bag metadata, the summary and the footer; idempotent. After an
        I/O error already raised to the caller, only releases the file."""
        with self._close_lock:  # a second caller waits for the first, then finds it closed
            if self._closed:
                return
            self._close()

    def _close(self) -> None:
        with self._lock:
            self._closing = True
            self._lock.notify()
        self._thread.join()
        self._closed = True
        try:
            if self._error is None:
                try:
                    self._add_bag_metadata()
                    self._writer.finish()
                    self._stream.flush()
                    self._release()
                    if self.layout == "rosbag2":
                        doc = {"rosbag2_bagfile_information": self._bag_metadata()}
                        (self.path / "metadata.yaml").write_text(_dump_yaml(doc))
                except OSError as e:
                    self._error = self._recording_error(e)
            if self._error is not None and not self._error_reported:
                self._error_reported = True
                raise self._error
        finally:
            self._release()

    @property
    def error(self) -> RecordingError | None:
        """The I/O error that ended the recording, if any."""
        return self._error

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals -------------------------------------------------------------------------------
    def _check_usable(self) -> None:  # with the lock held
        if self._error is not None:
            self._error_reported = True
            raise self._error
        if self._closing:
            raise ValueError(f"recording {self.file} is closed")

    def _recording_error(self, e: OSError) -> RecordingError:
        reason = "disk full" if e.errno == errno_codes.ENOSPC else (e.strerror or str(e))
        err = RecordingError(e.errno, f"recording to {self.file} stopped: {reason}")
        err.filename = str(self.file)
        return err

    def _release(self) -> None:
        if self._stream is not None:
            stream, self._stream = self._stream, None
            try:
                stream.close()  # may flush the buffer again and fail again: nothing left to save
            except OSError:
                pass

    def _run(self) -> None:
        """Writer thread: drain the queue into mcap, flush chunks on time, stop on close."""
        channels: dict[str, int] = {}
        schemas: dict[str, int] = {}
        unflushed_since = None  # monotonic time of the oldest message not yet in the file
        while True:
            with self._lock:
                while not (self._queue or self._closing or self._flush_wanted > self._flush_done):
                    timeout = None if unflushed_since is None else unflushed_since + self.chunk_seconds - time.monotonic()
                    if timeout is not None and timeout <= 0:
                        break
                    self._lock.wait(timeout)
                batch, self._queue = self._queue, collections.deque()
                self._queued_bytes = 0
                closing, wanted = self._closing, self._flush_wanted
            try:
                flush_now = False
                for item in batch:
                    if item[0] == "metadata":
                        self._writer.add_metadata(item[1], item[2])
                        flush_now = True
                    elif item[0] == "topic":
                        _, topic, type_name, schema, channel_meta = item
                        if type_name not in schemas:
                            schemas[type_name] = self._writer.register_schema(type_name, "ros2msg", schema)
                        channels[topic] = self._writer.register_channel(topic, "cdr", schemas[type_name], channel_meta)
                    else:
                        _, topic, log_ns, pub_ns, data = item
                        self._writer.add_message(channels[topic], log_ns, data, pub_ns)
                        self._counts[topic] += 1
                        self.message_count += 1
                        self._start_ns = log_ns if self._start_ns is None else min(self._start_ns, log_ns)
                        self._end_ns = log_ns if self._end_ns is None else max(self._end_ns, log_ns)
                        if unflushed_since is None:
                            unflushed_since = time.monotonic()
                due = unflushed_since is not None and time.monotonic() - unflushed_since >= self.chunk_seconds
                if due or flush_now or wanted > self._flush_done:
                    self._writer.flush()  # closes the open chunk and flushes the file
                    unflushed_since = None
            except OSError as e:
                with self._lock:
                    self._error = self._recording_error(e)
                    self._lock.notify_all()
                self._release()
                return
            with self._lock:
                self._flush_done = max(self._flush_done, wanted)
                self._lock.notify_all()
                if closing and not self._queue:
                    return

    def _bag_metadata(self) -> dict:
        """rosbag2_storage::BagMetadata as yaml.hpp encodes it (version 9), keys in its order."""
        start = _NEVER_NS if self._start_ns is None else self._start_ns
        duration = 0 if self._start_ns is None else self._end_ns - self._start_ns
        name = self.file.name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": meta, "message_count": self._counts[topic]} for topic, meta in self._topics.items()
            ],
            "compression_format": "",  # rosbag2 file/message compression: never with mcap chunks
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self.message_count,
                }
            ],
            "custom_data": None,
            "ros_distro": os.environ.get("ROS_DISTRO") or ROS_DISTRO,
        }

    def _add_bag_metadata(self) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(self._bag_metadata())})


# -- readers ---------------------------------------------------------------------------------------
try:
    from zstandard import ZstdError as _ZstdError
except ImportError:  # mcap then reads no zstd chunk at all
    _ZstdError = McapError
_DAMAGE = (McapError, ValueError, KeyError, struct.error, _ZstdError)  # where a reader stops


class _ExactReads:
    """A file whose short read raises EndOfFile, so a record cut off at the end of a killed
    recording stops the stream reader instead of being parsed from a partial buffer."""

    def __init__(self, f):
        self._f = f

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise EndOfFile()
        return data


def _mcap_files(path) -> list[Path]:
    path = Path(path)
    if not path.is_dir():
        return [path]
    meta = path / "metadata.yaml"
    if meta.is_file():
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        return [path / p for p in info["relative_file_paths"]]
    # A killed `ros2 bag record` (or McapRecorder) leaves no metadata.yaml: files in split order.
    def index(p: Path):
        tail = p.stem.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else 0, p.name)

    files = sorted(path.glob("*.mcap"), key=index)
    if not files:
        raise FileNotFoundError(errno_codes.ENOENT, "no .mcap file in the bag folder", str(path))
    return files


def _scan(file: Path, topics, state: dict):
    """Messages of one file in file order, from the first byte; stops at a truncation.
    Fills `state` with header, channels (topic -> (type, metadata)), counts, times, truncated."""
    state.update(header=None, channels={}, counts=collections.Counter(), start=None, end=None, truncated=True)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with open(file, "rb") as f:
        reader = StreamReader(_ExactReads(f), validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic, type_name = channels[record.channel_id]
                    state["counts"][topic] += 1
                    t = record.log_time
                    state["start"] = t if state["start"] is None else min(state["start"], t)
                    state["end"] = t if state["end"] is None else max(state["end"], t)
                    if topics is None or topic in topics:
                        yield topic, type_name, t, record.data
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    type_name = schemas.get(record.schema_id, "")
                    channels[record.id] = (record.topic, type_name)
                    state["channels"][record.topic] = (type_name, dict(record.metadata))
                elif isinstance(record, Header):
                    state["header"] = record
                elif isinstance(record, Footer):
                    state["truncated"] = False
        except _DAMAGE as e:  # EndOfFile at the cut; CRC, decompression or parse errors past it
            state["error"] = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def read_messages(path, topics=None):
    """(topic, type_name, log_time_ns, data) of every message, in file order, from a finished
    .mcap, a rosbag2 folder or a recording cut short (up to its last complete chunk)."""
    wanted = None if topics is None else {_absolute(t) for t in ([topics] if isinstance(topics, str) else topics)}
    for file in _mcap_files(path):
        yield from _scan(file, wanted, {})


def _has_footer(f) -> bool:
    # Checked by hand before mcap's get_summary, which would otherwise parse whatever bytes end a
    # truncated file as a record (and may try to allocate a bogus multi-GB length).
    size = f.seek(0, os.SEEK_END)
    if size < 8 + _FOOTER_RECORD + 8:
        return False
    f.seek(size - _FOOTER_RECORD - 8)
    tail = f.read(_FOOTER_RECORD + 8)
    return tail[-8:] == MCAP0_MAGIC and tail[0] == Opcode.FOOTER and struct.unpack_from("<Q", tail, 1)[0] == 20


def _indexed_summary(file: Path):
    """Summary of a finished file from its summary section, or None where it has none (cut short)."""
    with open(file, "rb") as f:
        if not _has_footer(f):
            return None
        f.seek(0)
        try:
            reader = make_reader(f)
            s = reader.get_summary()
            header = reader.get_header()
        except (McapError, ValueError, struct.error):
            return None
    if s is None or s.statistics is None:
        return None
    types = {sid: sc.name for sid, sc in s.schemas.items()}
    st = s.statistics
    counts = collections.Counter()
    for cid, n in st.channel_message_counts.items():
        counts[s.channels[cid].topic] += n
    return {
        "header": header,
        "channels": {c.topic: (types.get(c.schema_id, ""), dict(c.metadata)) for c in s.channels.values()},
        "counts": counts,
        "start": st.message_start_time if st.message_count else None,
        "end": st.message_end_time if st.message_count else None,
        "truncated": False,
    }


def read_metadata(path) -> dict[str, dict[str, str]]:
    """The Metadata records of a recording by name (the last of a name wins, as in rosbag2):
    e.g. "rosbag2" (the bag metadata YAML) and whatever `McapRecorder.add_metadata` stored."""
    out: dict[str, dict[str, str]] = {}
    for file in _mcap_files(path):
        with open(file, "rb") as f:
            if _has_footer(f):
                f.seek(0)
                try:
                    for record in make_reader(f).iter_metadata():
                        out[record.name] = dict(record.metadata)
                    continue
                except (McapError, ValueError, struct.error):
                    pass  # a damaged summary: read the file through below
            f.seek(0)
            try:  # chunks are skipped, not decompressed: metadata records sit between them
                for record in StreamReader(_ExactReads(f), emit_chunks=True).records:
                    if isinstance(record, Metadata):
                        out[record.name] = dict(record.metadata)
            except _DAMAGE:
                pass  # cut short: what came before the cut is all there is
    return out


def summary(path) -> dict:
    """What a recording holds: topics (type, count, QoS YAML, type hash), types, message count,
    start/end log times [ns], and `truncated` (a file without its summary and footer, as a killed
    recorder or a full disk leaves it; then counted by reading it through)."""
    files = _mcap_files(path)
    out = {
        "path": str(path), "files": [str(f) for f in files], "profile": None, "library": None,
        "topics": {}, "types": [], "message_count": 0, "start_ns": None, "end_ns": None, "truncated": False,
    }
    for file in files:
        state = _indexed_summary(file)
        if state is None:
            state = {}
            for _ in _scan(file, None, state):
                pass
        header = state["header"]
        if header is not None and out["profile"] is None:
            out["profile"], out["library"] = header.profile, header.library
        for topic, (type_name, meta) in state["channels"].items():
            entry = out["topics"].setdefault(
                topic,
                {"type": type_name, "count": 0, "offered_qos_profiles": meta.get("offered_qos_profiles", ""),
                 "topic_type_hash": meta.get("topic_type_hash", "")},
            )
            entry["count"] += state["counts"][topic]
        if state["start"] is not None:
            out["start_ns"] = state["start"] if out["start_ns"] is None else min(out["start_ns"], state["start"])
            out["end_ns"] = state["end"] if out["end_ns"] is None else max(out["end_ns"], state["end"])
        out["truncated"] |= state["truncated"]
        if state.get("error"):
            out.setdefault("errors", []).append(f"{file}: {state['error']}")
    out["message_count"] = sum(t["count"] for t in out["topics"].values())
    out["types"] = sorted({t["type"] for t in out["topics"].values()})
    return out
