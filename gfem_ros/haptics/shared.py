"""The shared-memory channel between the simulation (the node) and its renderer process.

One `multiprocessing.shared_memory` segment, created by the node, attached by the child:

    model     node -> child: the latest local contact model, the 38 values of
              `msg_adapters.local_model` plus [model sequence, monotonic time written [s]]
    settings  node -> child: the renderer's settings as JSON (rate, limits, frames, pose checks)
    status    child -> node: the renderer's counters, its last wrench, its pid and heartbeat
    pose      child -> node: the latest pose it accepted (scene frame): position, quaternion,
              stamp (sec, nanosec), count; the simulation steps with it. The child is the only
              reader of the device's 1 kHz pose stream: the node's executor takes none of it
    poses     child -> node: the serialized poses it received (refused ones too), for the
              node's recording (written only while the node records)
    wrenches  child -> node: the serialized wrenches it published, for the node's recording

Each of the first three is a seqlock (one writer): the writer makes the sequence odd, writes,
makes it even again; a reader copies between two reads of the sequence and retries when it was
odd or changed, so a snapshot is never torn and a writer never waits for a reader (a renderer
that stalls cannot stall the simulation, nor the reverse). This relies on the stores becoming
visible in program order, as x86-64 guarantees (numpy writes them one C call after another);
a writer that dies mid-write leaves the sequence odd, and `read` gives up (None) after a few
retries, which the renderer treats as no new model (it goes stale and fades).
The pose and wrench logs are rings of fixed slots, each stamped with its index after it is written.
"""

from __future__ import annotations

import json
import os
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from msg_adapters.local_model import SIZE as MODEL_VALUES

__all__ = ["MODEL_SIZE", "STATUS_FIELDS", "MessageLog", "SeqLock", "SharedChannel"]

MODEL_SIZE = MODEL_VALUES + 2
"""The model block: the layout's values, then the model sequence and the monotonic time written."""

STATUS_FIELDS = (
    "pid", "heartbeat", "ticks", "misses", "wrenches", "latency_ms_median", "latency_ms_p99", "dissipated_j",
    "force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z", "stamp_sec", "stamp_nanosec", "state",
    "model_age_s", "poses_rejected", "resets", "priority", "poses_received", "poses_too_old", "pose_resettles",
)
"""The renderer's status values (float64 each): counters since it started; `state` is one of
STATES; force and torque are the last published wrench (tool frame) and its stamp."""

STATES = ("starting", "running", "parent_lost", "stopped")
PRIORITIES = ("normal", "nice", "SCHED_FIFO")  # the words raise_priority's answers start with
"""`priority` in the status: the first word of what gfem_ros.realtime.raise_priority got."""

POSE_SIZE = 10
"""The pose block: position xyz [m], quaternion xyzw, stamp sec and nanosec (exact in float64),
count of accepted poses."""

_SETTINGS_BYTES = 8192
_SLOT_BYTES = 256  # index, length, time_ns (8 bytes each), then the CDR bytes
_SLOT_DATA = _SLOT_BYTES - 24


class SeqLock:
    """`count` values of `dtype` at `offset` of `buf`, written whole by one process, read whole
    by any (see the module docstring)."""

    def __init__(self, buf, offset: int, count: int, dtype=np.float64):
        self._seq = np.ndarray((1,), np.uint64, buf, offset)
        self._data = np.ndarray((count,), dtype, buf, offset + 8)

    @staticmethod
    def nbytes(count: int, dtype=np.float64) -> int:
        return 8 + ((count * np.dtype(dtype).itemsize + 7) // 8) * 8

    def write(self, values) -> None:
        s = int(self._seq[0])
        self._seq[0] = s + 1  # odd: a write is under way
        self._data[:] = values
        self._seq[0] = s + 2

    @property
    def sequence(self) -> int:
        """How many writes completed so far times two (odd while one is under way)."""
        return int(self._seq[0])

    def read(self, retries: int = 8):
        """(values copy, sequence) of a completed write, or None if none could be read whole in
        `retries` tries (the caller keeps what it had). Few tries, no waiting: a reader thread
        that loses the interpreter lock between its two reads of the sequence sees the writer
        move on at every try, and a long retry loop stalled the node's threads for seconds."""
        for _ in range(retries):
            s = int(self._seq[0])
            if not s & 1:
                data = self._data.copy()
                if int(self._seq[0]) == s:
                    return data, s
        return None

    def release(self) -> None:
        self._seq = self._data = None


class MessageLog:
    """A ring of `capacity` slots: the child appends the bytes of each message, the node drains
    them in order. A slot overwritten before it was drained is counted in `dropped`."""

    def __init__(self, buf, offset: int, capacity: int):
        self.capacity = capacity
        self._head = np.ndarray((1,), np.uint64, buf, offset)  # slots written so far
        self._slots = np.ndarray((capacity, _SLOT_BYTES), np.uint8, buf, offset + 8)
        self._meta = np.ndarray((capacity, 3), np.uint64, buf, offset + 8, strides=(_SLOT_BYTES, 8))
        self.tail = 0  # the reader's: slots drained so far
        self.dropped = 0

    @staticmethod
    def nbytes(capacity: int) -> int:
        return 8 + capacity * _SLOT_BYTES

    def append(self, data: bytes, time_ns: int) -> bool:
        """Append one message (False, not stored, if longer than a slot holds)."""
        if len(data) > _SLOT_DATA:
            return False
        i = int(self._head[0])
        k = i % self.capacity
        self._meta[k, 0] = 0  # invalid while it is rewritten
        self._slots[k, 24:24 + len(data)] = np.frombuffer(data, np.uint8)
        self._meta[k, 1], self._meta[k, 2] = len(data), time_ns
        self._meta[k, 0] = i + 1
        self._head[0] = i + 1
        return True

    def drain(self):
        """[(bytes, time_ns)] appended since the last drain, oldest first."""
        head = int(self._head[0])
        if head - self.tail > self.capacity:
            self.dropped += head - self.tail - self.capacity
            self.tail = head - self.capacity
        out = []
        for i in range(self.tail, head):
            k = i % self.capacity
            index, length, time_ns = (int(v) for v in self._meta[k])
            data = self._slots[k, 24:24 + length].tobytes()
            if index != i + 1 or int(self._meta[k, 0]) != i + 1:  # overwritten while read
                self.dropped += 1
                continue
            out.append((data, time_ns))
        self.tail = head
        return out

    def release(self) -> None:
        self._head = self._slots = self._meta = None


class SharedChannel:
    """The segment and its parts. `SharedChannel.create()` in the node, `attach(name)` in the
    child; `close()` in both (the creator also removes the segment)."""

    LOG_SLOTS = 8192  # 8 s of messages at 1 kHz between two drains

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool):
        self.shm, self.owner, self.name = shm, owner, shm.name
        buf, offset = shm.buf, 0
        self.model = SeqLock(buf, offset, MODEL_SIZE)
        offset += SeqLock.nbytes(MODEL_SIZE)
        self.settings = SeqLock(buf, offset, _SETTINGS_BYTES, np.uint8)
        offset += SeqLock.nbytes(_SETTINGS_BYTES, np.uint8)
        self.status = SeqLock(buf, offset, len(STATUS_FIELDS))
        offset += SeqLock.nbytes(len(STATUS_FIELDS))
        self.pose = SeqLock(buf, offset, POSE_SIZE)
        offset += SeqLock.nbytes(POSE_SIZE)
        self.poses = MessageLog(buf, offset, self.LOG_SLOTS)
        offset += MessageLog.nbytes(self.LOG_SLOTS)
        self.wrenches = MessageLog(buf, offset, self.LOG_SLOTS)

    @classmethod
    def size(cls) -> int:
        return (SeqLock.nbytes(MODEL_SIZE) + SeqLock.nbytes(_SETTINGS_BYTES, np.uint8)
                + SeqLock.nbytes(len(STATUS_FIELDS)) + SeqLock.nbytes(POSE_SIZE) + 2 * MessageLog.nbytes(cls.LOG_SLOTS))

    @classmethod
    def create(cls) -> SharedChannel:
        shm = shared_memory.SharedMemory(create=True, size=cls.size())
        shm.buf[:] = bytes(shm.size)  # sequences 0: nothing written yet
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> SharedChannel:
        shm = shared_memory.SharedMemory(name=name)
        # Python < 3.13 registers an attached segment with this process's resource tracker,
        # which would remove it when this process exits: it is the creator's to remove.
        resource_tracker.unregister(shm._name, "shared_memory")
        return cls(shm, owner=False)

    def write_settings(self, settings: dict) -> None:
        text = json.dumps(settings).encode()
        if len(text) > _SETTINGS_BYTES - 8:
            raise ValueError(f"renderer settings are {len(text)} bytes of JSON; at most {_SETTINGS_BYTES - 8} fit")
        block = np.zeros(_SETTINGS_BYTES, np.uint8)
        block[:8] = np.frombuffer(np.uint64(len(text)).tobytes(), np.uint8)
        block[8:8 + len(text)] = np.frombuffer(text, np.uint8)
        self.settings.write(block)

    def read_settings(self):
        """(settings dict, sequence), or None before the first write (or if unreadable)."""
        got = self.settings.read()
        if got is None or got[1] == 0:
            return None
        block, seq = got
        length = int(np.frombuffer(block[:8].tobytes(), np.uint64)[0])
        return json.loads(block[8:8 + length].tobytes()), seq

    def write_status(self, values: dict) -> None:
        self.status.write([float(values.get(k, 0.0)) for k in STATUS_FIELDS])

    def read_status(self) -> dict | None:
        got = self.status.read()
        if got is None or got[1] == 0:
            return None
        return dict(zip(STATUS_FIELDS, got[0].tolist()))

    def close(self) -> None:
        for part in (self.model, self.settings, self.status, self.pose, self.poses, self.wrenches):
            part.release()  # no views left: the mapping can close
        self.shm.close()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass
