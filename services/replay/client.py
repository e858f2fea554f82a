"""The learner's side of the replay: ask for batches (and status) over Zenoh queries.

    client = ReplayClient(session, run="r1")
    batch = client.sample("model", 32, timeout=5.0)   # dict of numpy arrays (batch contract)

`sample` raises `SampleError(reason)` when the replay answers with an error (reasons
"rate_limited", "insufficient_data", "busy", ... : retry later) and `ReplayUnavailable`
when no replay answers in time. Arrays are read-only views into one `bytes` copy of the
received payload (the only copy made on this side). Several threads may call `sample` at
once (a learner keeps a few requests in flight); `Prefetcher` does that for one batch kind.

By default a client calls `keep_large_allocations()` (process-wide, glibc only): without it
every 47 MB batch lands in freshly mapped memory and its copy costs page faults (about
3x slower). Pass `reuse_memory=False` to leave malloc alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools
import logging
import queue
import sys
import threading
import time

import numpy as np
import zenoh

from proto import keys
from proto.errors import ProtocolError
from proto.limits import DEFAULT_LIMITS, Limits
from proto.messages import Batch, ErrorReply, SampleRequest, Status

log = logging.getLogger(__name__)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)
_malloc_tuned: bool | None = None


def keep_large_allocations(limit_bytes: int = 1 << 30) -> bool:
    """Have glibc malloc serve allocations under `limit_bytes` from its heap and keep what
    is freed, so that each batch reuses memory already mapped instead of page-faulting
    fresh pages. Process-wide and idempotent; True where it took effect (Linux, glibc)."""
    global _malloc_tuned
    if _malloc_tuned is None:
        _malloc_tuned = False
        name = ctypes.util.find_library("c") if sys.platform.startswith("linux") else None
        try:
            libc = ctypes.CDLL(name or "libc.so.6")
            _malloc_tuned = bool(
                libc.mallopt(_M_MMAP_THRESHOLD, int(limit_bytes))
                and libc.mallopt(_M_TRIM_THRESHOLD, int(limit_bytes))
            )
        except (OSError, AttributeError):
            pass
        log.debug("malloc keeps large allocations: %s", _malloc_tuned)
    return _malloc_tuned


class SampleError(RuntimeError):
    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"replay refused the sample: {reason}: {detail}")
        self.reason = reason
        self.detail = detail


class ReplayUnavailable(TimeoutError):
    """No replay answered the query in time."""


class ReplayClient:
    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        limits: Limits = DEFAULT_LIMITS,
        slack_s: float = 10.0,
        reuse_memory: bool = True,
    ):
        self.session = session
        self.run = keys.check_id(run, "run")
        self.limits = limits
        self.slack_s = slack_s  # transfer time allowed on top of the replay's limiter wait
        self._ids = itertools.count(1)
        # seconds spent, summed over batches: waiting for the reply, copying it out of
        # Zenoh, decoding it (wall; *_cpu: this thread's CPU)
        self.timing = dict.fromkeys(
            ("wait", "copy", "decode", "copy_cpu", "decode_cpu", "batches"), 0.0
        )
        if reuse_memory:
            keep_large_allocations()

    def sample(self, kind: str, batch_size: int, timeout: float = 5.0) -> dict[str, np.ndarray]:
        """One batch of `kind` ("model", "sac", "misaligned"); waits at most timeout + slack."""
        req = SampleRequest(self.run, kind, int(batch_size), float(timeout), next(self._ids))
        t0 = time.perf_counter()
        replies = self.session.get(
            keys.sample(self.run),
            payload=req.encode(),
            timeout=float(timeout) + self.slack_s,
            congestion_control=zenoh.CongestionControl.BLOCK,
            target=zenoh.QueryTarget.BEST_MATCHING,
        )
        for reply in replies:
            if reply.ok is not None:
                t1, c1 = time.perf_counter(), time.thread_time()
                data = reply.ok.payload.to_bytes()
                t2, c2 = time.perf_counter(), time.thread_time()
                batch = Batch.decode(data, self.limits, run=self.run)
                if batch.kind != kind or batch.request_id != req.request_id:
                    raise ProtocolError("bad_value", "batch answers another request")
                t3, c3 = time.perf_counter(), time.thread_time()
                tm = self.timing
                tm["wait"] += t1 - t0
                tm["copy"] += t2 - t1
                tm["decode"] += t3 - t2
                tm["copy_cpu"] += c2 - c1
                tm["decode_cpu"] += c3 - c2
                tm["batches"] += 1
                return batch.arrays()
            err = ErrorReply.decode(reply.err.payload.to_bytes(), self.limits, run=self.run)
            raise SampleError(err.reason, err.detail)
        raise ReplayUnavailable(
            f"no replay answered on {keys.sample(self.run)} within {timeout + self.slack_s}s"
        )

    def status(self, replay_id: str = "replay", timeout: float = 5.0) -> dict:
        """The counters of replay `replay_id` (Status.fields)."""
        for reply in self.session.get(keys.status(self.run, "replay", replay_id), timeout=timeout):
            if reply.ok is not None:
                return Status.decode(reply.ok.payload.to_bytes(), self.limits, run=self.run).fields
        raise ReplayUnavailable(
            f"replay {replay_id!r} of run {self.run!r} did not answer a status query"
        )


class Prefetcher:
    """Keep `depth` sample requests of one kind in flight; `get()` returns the next batch.

    Errors the replay answers with (rate limited, not enough data yet) are retried after
    `retry_s`; `get(timeout)` raises queue.Empty when no batch arrived in time.
    """

    def __init__(
        self,
        client: ReplayClient,
        kind: str,
        batch_size: int,
        depth: int = 2,
        timeout: float = 5.0,
        retry_s: float = 0.2,
    ):
        self.client, self.kind, self.batch_size, self.timeout, self.retry_s = (
            client,
            kind,
            batch_size,
            timeout,
            retry_s,
        )
        self._out: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self.errors: dict[str, int] = {}
        self._threads = [
            threading.Thread(target=self._loop, daemon=True, name=f"prefetch-{kind}-{i}")
            for i in range(depth)
        ]
        for t in self._threads:
            t.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                batch = self.client.sample(self.kind, self.batch_size, self.timeout)
            except (SampleError, ReplayUnavailable, ProtocolError) as e:
                reason = getattr(e, "reason", "unavailable")
                self.errors[reason] = self.errors.get(reason, 0) + 1
                self._stop.wait(self.retry_s)
                continue
            except Exception as e:  # anything else (a closing session, ...): this thread lives
                log.warning("prefetch %s: %s: %s", self.kind, type(e).__name__, e)
                reason = type(e).__name__
                self.errors[reason] = self.errors.get(reason, 0) + 1
                self._stop.wait(self.retry_s)
                continue
            while not self._stop.is_set():
                try:
                    self._out.put(batch, timeout=0.1)
                    break
                except queue.Full:
                    continue

    def get(self, timeout: float | None = None) -> dict[str, np.ndarray]:
        return self._out.get(timeout=timeout)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=self.timeout + self.client.slack_s)
