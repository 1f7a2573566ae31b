"""`gfem recover PATH`: complete a recording cut short (SIGKILL, power loss), as `ros2 bag
reindex` does for a bag: an .mcap without its summary and footer is rewritten with everything
up to its last complete record, then closed properly (summary, footer); a bag folder gets each
such piece recovered and its metadata.yaml rewritten from the pieces. Standard MCAP readers and
`rerun mcap check` then open it unaided.
"""

from __future__ import annotations

import collections
import os
from pathlib import Path

from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
import yaml

from gfem_ros.recording.metadata import METADATA_VERSION, ROS_DISTRO, dump_yaml
from gfem_ros.recording.reader import _DAMAGE, _ExactReads, _has_footer, _mcap_files, summary

__all__ = ["recover"]


def recover(path) -> dict:
    """Recover `path` (an .mcap or a bag folder) in place. Returns, per file, whether it was
    truncated and the messages it holds now."""
    path = Path(path)
    files = _pieces(path) if path.is_dir() else [path]
    report = {"path": str(path), "files": []}
    stats = []
    for file in files:
        truncated = not _complete(file)
        stats.append(_rewrite(file) if truncated else _read(file))
        report["files"].append({"file": str(file), "truncated": truncated, "messages": stats[-1]["count"]})
    if path.is_dir():
        (path / "metadata.yaml").write_text(dump_yaml({"rosbag2_bagfile_information": _bag_metadata(files, stats)}))
    return report


def _pieces(folder: Path) -> list[Path]:
    # The pieces on disk in split order: a metadata.yaml written at a split lists the open piece
    # too, but a piece opened after it was written is only on disk.
    def index(p: Path):
        tail = p.stem.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else 0, p.name)

    found = sorted(folder.glob("*.mcap"), key=index)
    return found or _mcap_files(folder)


def _complete(file: Path) -> bool:
    with open(file, "rb") as f:
        return _has_footer(f)


def _read(file: Path, writer: Writer | None = None) -> dict:
    """Every complete record of `file`, in order, into `writer` (if given); the statistics."""
    st = {"file": file.name, "count": 0, "start": None, "end": None, "topics": collections.Counter(), "channels": {}}
    schemas, channels = {}, {}  # old id -> new id
    with open(file, "rb") as f:
        try:
            for record in StreamReader(_ExactReads(f), validate_crcs=True).records:
                if isinstance(record, Header) and writer is not None:
                    writer.start(profile=record.profile, library=record.library)
                elif isinstance(record, Schema):
                    schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data) if writer else record.id
                elif isinstance(record, Channel):
                    st["channels"][record.id] = (record.topic, dict(record.metadata), record.schema_id)
                    if writer is not None:
                        channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                      schemas[record.schema_id], dict(record.metadata))
                elif isinstance(record, Metadata) and writer is not None:
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Message):
                    if writer is not None:
                        writer.add_message(channels[record.channel_id], record.log_time, record.data, record.publish_time,
                                           record.sequence)
                    st["count"] += 1
                    st["topics"][st["channels"][record.channel_id][0]] += 1
                    t = record.log_time
                    st["start"] = t if st["start"] is None else min(st["start"], t)
                    st["end"] = t if st["end"] is None else max(st["end"], t)
        except _DAMAGE:
            pass  # the cut: what came before it is all there is
    return st


def _rewrite(file: Path) -> dict:
    tmp = file.with_name(file.name + ".recovering")
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.NONE)  # as rosbag2 and McapRecorder write
        st = _read(file, writer)
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, file)  # atomic: a crash here leaves the truncated file, never half of each
    return st


def _bag_metadata(files: list[Path], stats: list[dict]) -> dict:
    """metadata.yaml's content for the pieces, from what they hold (as `ros2 bag reindex`)."""
    topics, counts = {}, collections.Counter()
    for st in stats:
        counts.update(st["topics"])
        for topic, meta, _ in st["channels"].values():
            if topic not in topics:
                topics[topic] = meta
    types = _channel_types(files)
    starts = [st["start"] for st in stats if st["start"] is not None]
    ends = [st["end"] for st in stats if st["end"] is not None]
    start = min(starts) if starts else 2**63 - 1
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": max(ends) - start if ends else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(st["count"] for st in stats),
        "topics_with_message_count": [
            {"topic_metadata": {"name": topic, "type": types.get(topic, ""), "serialization_format": "cdr",
                                "offered_qos_profiles": yaml.safe_load(meta.get("offered_qos_profiles") or "[]") or [],
                                "type_description_hash": meta.get("topic_type_hash", "")},
             "message_count": counts[topic]}
            for topic, meta in topics.items()
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.name for f in files],
        "files": [
            {"path": f.name, "starting_time": {"nanoseconds_since_epoch": 2**63 - 1 if st["start"] is None else st["start"]},
             "duration": {"nanoseconds": 0 if st["start"] is None else st["end"] - st["start"]}, "message_count": st["count"]}
            for f, st in zip(files, stats)
        ],
        "custom_data": None,
        "ros_distro": os.environ.get("ROS_DISTRO") or ROS_DISTRO,
    }


def _channel_types(files: list[Path]) -> dict[str, str]:
    """topic -> schema name, read from the pieces (all complete by now)."""
    out = {}
    for f in files:
        out.update({topic: t["type"] for topic, t in summary(f)["topics"].items()})
    return out
