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
import os
from pathlib import Path
import threading
import time

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from rclpy.qos import QoSProfile

from gfem_ros.recording.metadata import (METADATA_VERSION, ROS_DISTRO, absolute_topic, dump_yaml, message_definition,
                                         qos_dict, qos_profiles_yaml, type_hash)


__all__ = ["LIBRARY", "ROSBAG2_LIBRARY", "McapRecorder", "RecordingError"]

LIBRARY = f"gfem recorder ({LIBRARY_IDENTIFIER})"
ROSBAG2_LIBRARY = "libmcap 1.3.0"  # rosbag2 Jazzy vendors mcap C++ v1.3.0 (mcap_vendor/CMakeLists.txt)
DEFAULT_CHUNK_SIZE = 768 * 1024  # mcap::DefaultChunkSize, what rosbag2 uses unless configured
_NEVER_NS = 2**63 - 1  # rosbag2's starting_time of a bag with no message (time_point::max)
_COMPRESSION = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}


class RecordingError(OSError):
    """Writing the recording failed (disk full, I/O error). The recorder is finished: the file
    reads back up to its last complete chunk. `filename` is the file that failed."""




# -- writer ----------------------------------------------------------------------------------------
def _open_output(path: Path):
    """The binary stream the MCAP goes to (a seam for the tests' full-disk file)."""
    return open(path, "wb")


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
    split_seconds (rosbag2 layout only; 0: never), as `ros2 bag record --max-bag-duration`: once a
    message's log time is that far past its piece's first, the piece is finished (summary and
    footer: complete for any MCAP reader) and `<name>_1.mcap`, ... goes on, each with every schema,
    channel and metadata record again; `metadata.yaml` is rewritten at each split, so after a
    SIGKILL it lists the finished pieces, and only the last one needs `recover`.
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
        split_seconds: float = 0.0,
    ):
        if layout not in ("file", "rosbag2"):
            raise ValueError(f"layout must be 'file' or 'rosbag2', not {layout!r}")
        if split_seconds < 0 or (split_seconds > 0 and layout != "rosbag2"):
            raise ValueError(f"split_seconds is {split_seconds}: >= 0, and > 0 only with layout 'rosbag2' (pieces of a bag folder)")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, not {compression!r}")
        if not chunk_seconds > 0:
            raise ValueError(f"chunk_seconds must be > 0, got {chunk_seconds}")
        self.path = Path(path)
        self.layout = layout
        self.chunk_seconds = float(chunk_seconds)
        self.max_queue_bytes = int(max_queue_bytes)
        self.split_ns = int(round(float(split_seconds) * 1e9))
        self._library, self._chunk_size, self._compression = library, int(chunk_size), _COMPRESSION[compression]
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
        self._pieces = [_piece(self.file.name)]  # per-file statistics for metadata.yaml; the last is open
        self._records: list[tuple] = []  # the topic and metadata items written, replayed into each new piece
        self._schemas: dict[str, int] = {}  # type -> schema id, topic -> channel id, in the open piece
        self._channels: dict[str, int] = {}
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
            self._open(self.file)
        except OSError as e:
            self._release()
            raise self._recording_error(e) from e
        self._thread = threading.Thread(target=self._run, name="gfem-recorder", daemon=True)
        self._thread.start()

    # -- public API ----------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, qos) -> None:
        """Declare a topic before writing to it; `qos` is the publisher's QoSProfile (or a depth)."""
        topic = absolute_topic(topic)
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
            "offered_qos_profiles": [qos_dict(qos)],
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
        topic = absolute_topic(topic)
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
                        (self.path / "metadata.yaml").write_text(dump_yaml(doc))
                except OSError as e:
                    self._error = self._recording_error(e)
            if self._error is not None and not self._error_reported:
                self._error_reported = True
                raise self._error
        finally:
            self._release()

    @property
    def queued_bytes(self) -> int:
        """Bytes written but not yet on disk (the writer thread's backlog)."""
        return self._queued_bytes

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

    def _open(self, file: Path) -> None:
        self._stream = _open_output(file)
        self._writer = Writer(self._stream, chunk_size=self._chunk_size, compression=self._compression)
        self._writer.start(profile="ros2", library=self._library)
        self._stream.flush()
        self._schemas, self._channels = {}, {}

    def _write_record(self, item) -> None:
        if item[0] == "metadata":
            self._writer.add_metadata(item[1], item[2])
        else:
            _, topic, type_name, schema, channel_meta = item
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(type_name, "ros2msg", schema)
            self._channels[topic] = self._writer.register_channel(topic, "cdr", self._schemas[type_name], channel_meta)

    def _split(self) -> None:
        """Finish the open piece and go on in the next one (writer thread)."""
        self._add_bag_metadata()
        self._writer.finish()
        self._stream.flush()
        self._release()
        self.file = self.path / f"{self.path.name}_{len(self._pieces)}.mcap"
        self._pieces.append(_piece(self.file.name))
        (self.path / "metadata.yaml").write_text(dump_yaml({"rosbag2_bagfile_information": self._bag_metadata()}))
        self._open(self.file)
        for item in self._records:
            self._write_record(item)
        self._writer.flush()

    def _run(self) -> None:
        """Writer thread: drain the queue into mcap, flush chunks on time, split, stop on close."""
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
                    if item[0] in ("metadata", "topic"):
                        self._records.append(item)
                        self._write_record(item)
                        flush_now |= item[0] == "metadata"
                    else:
                        _, topic, log_ns, pub_ns, data = item
                        piece = self._pieces[-1]
                        if self.split_ns and piece["start"] is not None and log_ns - piece["start"] >= self.split_ns:
                            self._split()
                            piece, unflushed_since = self._pieces[-1], None
                        self._writer.add_message(self._channels[topic], log_ns, data, pub_ns)
                        self._counts[topic] += 1
                        self.message_count += 1
                        self._start_ns = log_ns if self._start_ns is None else min(self._start_ns, log_ns)
                        self._end_ns = log_ns if self._end_ns is None else max(self._end_ns, log_ns)
                        piece["start"] = log_ns if piece["start"] is None else min(piece["start"], log_ns)
                        piece["end"] = log_ns if piece["end"] is None else max(piece["end"], log_ns)
                        piece["count"] += 1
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
            "relative_file_paths": [p["path"] for p in self._pieces],
            "files": [
                {
                    "path": p["path"],
                    "starting_time": {"nanoseconds_since_epoch": _NEVER_NS if p["start"] is None else p["start"]},
                    "duration": {"nanoseconds": 0 if p["start"] is None else p["end"] - p["start"]},
                    "message_count": p["count"],
                }
                for p in self._pieces
            ],
            "custom_data": None,
            "ros_distro": os.environ.get("ROS_DISTRO") or ROS_DISTRO,
        }

    def _add_bag_metadata(self) -> None:  # rosbag2 writes it into each file it closes
        self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(self._bag_metadata())})


def _piece(name: str) -> dict:
    """One file of a bag: its name and the log times [ns] and count of its messages."""
    return {"path": name, "start": None, "end": None, "count": 0}
