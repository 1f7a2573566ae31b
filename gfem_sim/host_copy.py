"""Device <-> host copies through reused pinned buffers.

`array.numpy()` on a CUDA array copies into freshly allocated pageable memory, which the driver
stages through a bounce buffer. On the H100 machine the node's divergence check, two such reads
of a 35k-tet block's node vectors (170 kB each) and numpy reductions on them, took 0.74 ms, and
its step in contact made ~35 such copies (check, residual, wrench, the local contact model's
solves; benchmarks/profile_node_step.py). Pinned (page-locked) buffers allocated once per use and
reused let the copy engine write straight into host memory.

On the CPU a device array already is host memory: `to_host` returns a view of the array itself
(it changes with it), `to_device` assigns.
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["HostCopies"]


class HostCopies:
    """Pinned host buffers, one per `key`, for copies of device arrays of one device.

    to_host(key, a): the values of `a` as a numpy array, valid until the next call with that key
    (copy it to keep it). to_device(a, values): a <- values (numpy, a's shape), through one
    staging buffer per shape and dtype.
    """

    def __init__(self, device):
        self.device = wp.get_device(device)
        self._buffers = {}

    def _buffer(self, key, like: wp.array) -> wp.array:
        buffer = self._buffers.get(key)
        if buffer is None or buffer.shape != like.shape or buffer.dtype != like.dtype:
            buffer = self._buffers[key] = wp.empty(like.shape, dtype=like.dtype, device="cpu", pinned=True)
        return buffer

    def to_host(self, key, a: wp.array) -> np.ndarray:
        if not self.device.is_cuda:
            return a.numpy()
        buffer = self._buffer(key, a)
        wp.copy(buffer, a)
        wp.synchronize_stream(wp.get_stream(self.device))
        return buffer.numpy()

    def to_device(self, a: wp.array, values: np.ndarray) -> None:
        if not self.device.is_cuda:
            a.assign(values)
            return
        buffer = self._buffer(("to_device", a.shape, a.dtype), a)
        # The buffer is reused: wait until its previous copy has left before overwriting it.
        wp.synchronize_stream(wp.get_stream(self.device))
        host = buffer.numpy()
        host[...] = np.reshape(values, host.shape)
        wp.copy(a, buffer)
