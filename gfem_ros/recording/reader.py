"""Reading session MCAP files (and rosbag2 folders of them), also files cut short by SIGKILL or a
full disk: readers stop cleanly at the first incomplete record."""


import collections
import errno as errno_codes
import os
from pathlib import Path
import struct

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC
import yaml

from gfem_ros.recording.metadata import absolute_topic


__all__ = ["read_messages", "read_metadata", "summary"]

_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc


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
    wanted = None if topics is None else {absolute_topic(t) for t in ([topics] if isinstance(topics, str) else topics)}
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
