"""Turning an encoded batch into what Zenoh sends, with as few passes over 47 MB as we can.

`BufferPool` keeps the bytearrays batches are gathered into (a fresh 47 MB bytearray costs
its page faults on every request). `PayloadMaker` copies one into a shared-memory buffer of
Zenoh's when it can: a receiver on the same host then maps the buffer instead of reading
47 MB off a socket (Zenoh sends the bytes as usual to one that cannot). Either way the
bytearray is copied, so it can be reused as soon as `zbytes()` returns.
"""

from __future__ import annotations

import logging
import os
import threading

import zenoh

log = logging.getLogger(__name__)

SHM_MIN_BYTES = 64 * 1024  # smaller payloads go the ordinary way


class BufferPool:
    """Bytearrays of exact sizes, reused; at most `keep` idle ones are kept."""

    def __init__(self, keep: int = 3):
        self.keep = keep
        self._free: list[bytearray] = []
        self._lock = threading.Lock()

    def take(self, nbytes: int) -> bytearray:
        with self._lock:
            for i, b in enumerate(self._free):
                if len(b) == nbytes:
                    return self._free.pop(i)
        return bytearray(nbytes)

    def give(self, buf: bytearray) -> None:
        with self._lock:
            self._free.append(buf)
            if len(self._free) > self.keep:
                self._free.pop(0)


class PayloadMaker:
    """`zbytes(buf)`: the zenoh.ZBytes of `buf`, from shared memory when it fits the pool.

    The pool (`pool_bytes`, 0 = never) is created on first use; if Zenoh cannot create it,
    everything goes the ordinary way. A buffer returns to the pool once every receiver has
    dropped it; when the pool is full (receivers holding many batches), the payload goes the
    ordinary way too. `counts` says how many went which way.
    """

    def __init__(self, pool_bytes: int, min_bytes: int = SHM_MIN_BYTES):
        self.pool_bytes = int(pool_bytes)
        self.min_bytes = int(min_bytes)
        self.counts = {"shm": 0, "plain": 0, "shm_full": 0}
        self._provider = None
        self._unavailable = self.pool_bytes <= 0
        self._lock = threading.Lock()

    def zbytes(self, buf: bytearray) -> zenoh.ZBytes:
        n = len(buf)
        if self.min_bytes <= n <= self.pool_bytes and not self._unavailable:
            shm_buf = self._alloc(n)
            if shm_buf is not None:
                shm_buf[:] = buf
                self.counts["shm"] += 1
                return zenoh.ZBytes(shm_buf)  # takes the shared buffer over, no copy
        self.counts["plain"] += 1
        return zenoh.ZBytes(buf)

    def _alloc(self, n: int):
        with self._lock:
            try:
                from zenoh import shm

                if self._provider is None:
                    _check_room(self.pool_bytes)
                    self._provider = shm.ShmProvider.default_backend(self.pool_bytes)
                    log.info("batches go through a %d MiB shared-memory pool", self.pool_bytes >> 20)
            except Exception as e:  # no shared memory here (build, platform, /dev/shm)
                log.warning("no shared-memory pool (%s); batches go the ordinary way", e)
                self._unavailable = True
                return None
            try:
                return self._provider.alloc(n, shm.GarbageCollect())
            except zenoh.ZError:
                self.counts["shm_full"] += 1
                return None

    def close(self) -> None:
        with self._lock:
            self._provider = None


def _check_room(pool_bytes: int, shm_dir: str = "/dev/shm") -> None:
    """Refuse a pool larger than the free space of the shared-memory filesystem: writing past
    a full tmpfs (Docker's default /dev/shm is 64 MiB) kills the process with SIGBUS."""
    try:
        st = os.statvfs(shm_dir)
    except (OSError, AttributeError):
        return  # no such filesystem here: Zenoh uses what the platform offers
    free = st.f_bavail * st.f_frsize
    if pool_bytes > free:
        raise OSError(
            f"{shm_dir} has {free >> 20} MiB free, less than the {pool_bytes >> 20} MiB pool "
            "(lower ReplayConfig.shm_pool_bytes or enlarge it, e.g. docker --shm-size)"
        )
