"""A small CDR (XCDR1, little-endian) writer and reader, with numpy blocks for array fields.

Why hand-written: a 50k-triangle surface mesh is 25k `geometry_msgs/Point` and 50k
`shape_msgs/MeshTriangle` objects. Building those rclpy message objects and calling
`rclpy.serialization.serialize_message` costs 0.1-0.3 s per frame (0.4-0.5 s for the Marker's
150k corner Points; docs/results/bench_adapters_cpu.md), far over the node's budget.
The maintained alternatives are per-element Python as well: `mcap_ros2`'s encoder (installed,
0.6.0) walks every field of every element and rejects numpy arrays; `rosbags`' serde is neither
installed nor pinned, and the project adds no dependency for this. Written here, a whole array
field is one `ndarray` block, so the mesh serializes in well under a millisecond.

The format is what Fast DDS (rmw_fastrtps_cpp, ROS 2 Jazzy) writes and `Publisher.publish(bytes)`
and MCAP (`message_encoding: cdr`) take:
- a 4-byte encapsulation header `00 01 00 00` (CDR_LE); offsets below are relative to its end;
- primitives aligned to their size (float64 to 8, as XCDR1 does; XCDR2 would cap it at 4);
- string: uint32 length including the NUL, the UTF-8 bytes, the NUL;
- sequence: uint32 element count, then the elements at their own alignment (no alignment for an
  empty sequence, as Fast DDS does); fixed arrays: the elements without a count.
Padding is written as zeros (Fast DDS leaves whatever was in its buffer).
"""

from __future__ import annotations

import struct

import numpy as np

from .errors import AdapterError

__all__ = ["CdrReader", "CdrWriter", "ENCAPSULATION_CDR_LE"]

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_STRUCTS = {c: struct.Struct("<" + c) for c in "bBhHiIqQfd?"}


class CdrWriter:
    """Appends fields in declaration order; `getvalue()` returns the serialized message."""

    __slots__ = ("_parts", "_offset", "padding")

    def __init__(self) -> None:
        self._parts: list = [ENCAPSULATION_CDR_LE]
        self._offset = 0  # bytes written after the header
        self.padding: list[tuple[int, int]] = []
        """(absolute offset, length) of every padding run written; tests mask these."""

    def align(self, size: int) -> None:
        pad = -self._offset % size
        if pad:
            self.padding.append((self._offset + 4, pad))
            self._parts.append(bytes(pad))
            self._offset += pad

    def _append(self, block) -> None:
        self._parts.append(block)
        self._offset += len(block)

    def scalar(self, code: str, value) -> None:
        """One primitive; `code` is a `struct` code (`I` uint32, `d` float64, `?` bool, ...)."""
        s = _STRUCTS[code]
        self.align(s.size)
        self._append(s.pack(value))

    def scalars(self, code: str, values) -> None:
        """Consecutive primitives of one type (a struct of float64s such as Pose, or a fixed array)."""
        s = _STRUCTS[code]
        self.align(s.size)
        self._append(struct.pack(f"<{len(values)}{code}", *values))

    def string(self, data: bytes) -> None:
        """A string field from its encoded bytes (see `_arrays.text` for the checks)."""
        self.scalar("I", len(data) + 1)
        self._append(data + b"\x00")

    def array(self, arr: np.ndarray) -> None:
        """A fixed-size array (or a run of homogeneous structs) from a little-endian ndarray."""
        if arr.size:
            self.align(arr.dtype.itemsize)
            self._append(memoryview(np.ascontiguousarray(arr).reshape(-1).view(np.uint8)))

    def sequence(self, arr: np.ndarray) -> None:
        """A sequence of `len(arr)` elements; a row of a 2-D `arr` is one struct element."""
        self.scalar("I", len(arr))
        self.array(arr)

    def getvalue(self) -> bytes:
        return b"".join(self._parts)


class CdrReader:
    """Reads fields in declaration order from a CDR_LE message; truncation raises `AdapterError`."""

    __slots__ = ("_data", "_pos", "_what")

    def __init__(self, data, what: str = "message") -> None:
        try:
            self._data = memoryview(data).cast("B")
        except TypeError as exc:
            raise AdapterError(f"{what} must be bytes-like, got {type(data).__name__}") from exc
        self._what = what
        if len(self._data) < 4:
            raise AdapterError(f"{what} is {len(self._data)} bytes, shorter than the 4-byte CDR header")
        if bytes(self._data[:2]) != ENCAPSULATION_CDR_LE[:2]:
            raise AdapterError(
                f"{what} has encapsulation {bytes(self._data[:2]).hex()}; only CDR_LE (0001) is supported"
            )
        self._pos = 4

    @property
    def remaining(self) -> int:
        """Bytes not yet read."""
        return max(0, len(self._data) - self._pos)

    def align(self, size: int) -> None:
        self._pos += -(self._pos - 4) % size

    def _take(self, n: int, field: str) -> memoryview:
        end = self._pos + n
        if end > len(self._data):
            raise AdapterError(
                f"{self._what} is truncated: {field} needs {n} bytes at offset {self._pos}, "
                f"{self.remaining} left"
            )
        view = self._data[self._pos : end]
        self._pos = end
        return view

    def scalar(self, code: str, field: str = "field"):
        s = _STRUCTS[code]
        self.align(s.size)
        return s.unpack(self._take(s.size, field))[0]

    def scalars(self, code: str, count: int, field: str = "field") -> tuple:
        s = _STRUCTS[code]
        self.align(s.size)
        return struct.unpack(f"<{count}{code}", self._take(s.size * count, field))

    def string(self, field: str = "string") -> str:
        n = self.scalar("I", field)
        if n == 0:  # not written by ROS, but readers accept it as ""
            return ""
        raw = self._take(n, field)
        if raw[-1] != 0:
            raise AdapterError(f"{self._what}: {field} is not NUL-terminated")
        try:
            return bytes(raw[:-1]).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise AdapterError(f"{self._what}: {field} is not valid UTF-8") from exc

    def array(self, dtype, shape: tuple, field: str = "array") -> np.ndarray:
        """A fixed array of `shape` (rows of homogeneous structs: `(count, 3)`), read-only view."""
        dtype = np.dtype(dtype)
        count = int(np.prod(shape))
        if count:
            self.align(dtype.itemsize)
        raw = self._take(dtype.itemsize * count, field)
        return np.frombuffer(raw, dtype=dtype, count=count).reshape(shape)

    def sequence(self, dtype, tail: tuple = (), field: str = "sequence") -> np.ndarray:
        """A sequence whose elements are `tail`-shaped blocks of `dtype` (Point: `tail=(3,)`)."""
        count = self.scalar("I", field)
        nbytes = count * int(np.prod(tail)) * np.dtype(dtype).itemsize
        if nbytes > self.remaining:  # checked before anything is allocated
            raise AdapterError(
                f"{self._what} is truncated: {field} declares {count} elements "
                f"({nbytes} bytes), only {self.remaining} bytes left"
            )
        return self.array(dtype, (count,) + tuple(tail), field)

    def sequence_view(self, field: str = "sequence") -> memoryview:
        """A uint8 sequence as a view into the message (no copy)."""
        count = self.scalar("I", field)
        return self._take(count, field)
