"""The replay's batch serving: sample queries in, batches (or the reason there is none) out.

    serving = BatchServer(cfg, store, sampler, limiter, metrics, limiter_wait, reject, stop)
    serving.on_query(query)        # the Zenoh queryable's callback: only enqueues
    serving.loop()                 # each of cfg.sample_threads threads runs this

A request never holds anything another request needs while it waits for the rate limiter:
waiting requests sit in a list (no thread, no lock held for them), and a worker serves the
first one the limiter allows (`try_sample(n, 0)`: check and record in one step), polling the
limiter in short slices while none can go. A request that can never be served (more windows
than the limiter can ever allow at once) fails at once with "rate_limited" and says why; one
that waits past its timeout too. The batch is gathered straight into a pooled buffer laid out
as the encoded Batch, copied once into Zenoh shared memory when Zenoh allows it, and the
buffer goes back to the pool.

Turning that buffer into what Zenoh sends takes as few passes over 47 MB as we can:
`BufferPool` keeps the bytearrays batches are gathered into (a fresh 47 MB bytearray costs
its page faults on every request); `PayloadMaker` copies one into a shared-memory buffer of
Zenoh's when it can, and a receiver on the same host then maps the buffer instead of reading
47 MB off a socket (Zenoh sends the bytes as usual to one that cannot). Either way the
bytearray is copied, so it can be reused as soon as `zbytes()` returns.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from proto import keys
from proto.errors import ProtocolError
from proto.messages import DEMO_WINDOWS, SAMPLE_KINDS, Batch, ErrorReply, SampleRequest
from services.metrics import ServiceMetrics
from services.replay.config import ReplayConfig
from services.replay.demo_store import MODEL_KINDS
from vtt.replay import NotEnoughData, RateLimiter, SequenceStore, WindowSampler

log = logging.getLogger(__name__)

_SAMPLE_POLL_S = 0.02  # a worker re-checks the waiting requests at least this often
SHM_MIN_BYTES = 64 * 1024  # smaller payloads go the ordinary way


class BatchServer:
    def __init__(self, cfg: ReplayConfig, store: SequenceStore, sampler: WindowSampler,
                 limiter: RateLimiter, metrics: ServiceMetrics, limiter_wait,
                 reject: Callable[[str], None], stop: threading.Event, demos=None):
        self.cfg = cfg
        self.demos = demos  # a services.replay.demo_store.DemoStore, or None
        self.run = cfg.run
        self.limits = cfg.limits
        self.store, self.sampler, self.limiter = store, sampler, limiter
        self._reject = reject
        self._stop = stop
        self.m_limiter_wait = limiter_wait  # the replay's histogram, op="sample" here
        self._buffers = BufferPool(keep=cfg.sample_threads + 1)
        self._payload = PayloadMaker(cfg.shm_pool_bytes)
        m = metrics
        self.m_samples = m.counter("samples_served", "batches served, by kind", ["kind"],
                                   known={"kind": SAMPLE_KINDS})
        self.m_windows = m.counter("windows_served", "windows served in batches")
        self.m_demo_windows = m.counter("demo_windows_served",
                                        "demonstration windows served in model and SAC batches")
        self.m_stage = m.histogram(
            "sample_stage", "seconds",
            "one stage of serving a batch: gather (limiter wait excluded), payload, reply",
            ["stage"])
        self.m_sample = m.histogram(
            "sample_latency", "seconds", "query received -> batch replied", ["kind"])
        self._sample_q: queue.Queue = queue.Queue(maxsize=cfg.sample_queue)
        self._waiting: list[tuple] = []  # (query, t0, request, deadline) waiting on the limiter
        self._wait_lock = threading.Lock()
        # wall seconds per stage of serving batches (and thread CPU seconds), summed
        self.stage_seconds = dict.fromkeys(
            ("gather", "payload", "reply", "gather_cpu", "payload_cpu", "batches"), 0.0
        )

    def on_query(self, query: zenoh.Query) -> None:
        try:
            if self._sample_q.qsize() + len(self._waiting) >= self.cfg.sample_queue:
                raise queue.Full
            self._sample_q.put_nowait((query, time.perf_counter()))
        except queue.Full:
            self._reject("busy")
            self._reply_err(
                query, "busy", f"{self.cfg.sample_queue} sample requests already queued"
            )

    def status_fields(self) -> dict[str, int | float]:
        st = self.stage_seconds
        return {
            "batches_served": int(st["batches"]),
            "batches_shm": self._payload.counts["shm"],
            "sample_gather_s": round(st["gather"], 6),
            "sample_payload_s": round(st["payload"], 6),
            "sample_reply_s": round(st["reply"], 6),
            "sample_gather_cpu_s": round(st["gather_cpu"], 6),
            "sample_payload_cpu_s": round(st["payload_cpu"], 6),
        }

    def close(self) -> None:
        """Answer the requests still waiting for the limiter ("busy"), free the shm pool."""
        with self._wait_lock:
            waiting, self._waiting[:] = list(self._waiting), []
        for w in waiting:
            self._reply_err(w[0], "busy", "the replay is shutting down")
            with contextlib.suppress(Exception):
                w[0].drop()
        self._payload.close()

    def loop(self) -> None:
        while not self._stop.is_set():
            self._take_queries(block=not self._waiting)
            item = self._next_servable()
            if item is None:
                with self._wait_lock:
                    smallest = min((w[2].batch_size for w in self._waiting), default=0)
                if smallest:
                    self.limiter.wait_can_sample(smallest, _SAMPLE_POLL_S)
                continue
            query = item[0]
            try:
                self._serve(*item)
            except Exception:
                log.exception("replay sample request failed")
                self._reply_err(query, "store_error", "internal error while sampling")
            finally:
                query.drop()  # finalises the query (its last reply is sent)

    def _take_queries(self, block: bool) -> None:
        """Decode the queries received into `_waiting` (answering bad and hopeless ones)."""
        while True:
            try:
                if block:
                    query, t0 = self._sample_q.get(timeout=0.1)
                    block = False
                else:
                    query, t0 = self._sample_q.get_nowait()
            except queue.Empty:
                return
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                req = SampleRequest.decode(payload, self.limits, run=self.run)
            except ProtocolError as e:
                self._reject(e.reason)
                self._reply_err(query, e.reason, e.detail)
                query.drop()
                continue
            most = self.limiter.max_sample
            if req.batch_size > most:
                self._reject("rate_limited")
                self._reply_err(
                    query,
                    "rate_limited",
                    f"{req.batch_size} windows can never be served at once: this replay's "
                    f"rate limiter allows at most {most:g} per sample (2 x error_buffer)",
                )
                query.drop()
                continue
            with self._wait_lock:
                self._waiting.append((query, t0, req, t0 + req.timeout))

    def _next_servable(self) -> tuple | None:
        """The oldest waiting request the limiter lets through now (recorded); expired ones
        are answered "rate_limited"."""
        now = time.perf_counter()
        expired, chosen = [], None
        with self._wait_lock:
            keep = []
            for w in self._waiting:
                if chosen is None and self.limiter.try_sample(w[2].batch_size, 0.0):
                    chosen = w
                elif now >= w[3]:
                    expired.append(w)
                else:
                    keep.append(w)
            self._waiting[:] = keep
        for query, t0, req, _ in expired:
            self.m_limiter_wait.labels(op="sample").observe(now - t0)
            self._reject("rate_limited")
            self._reply_err(
                query,
                "rate_limited",
                f"limiter did not allow {req.batch_size} samples in {req.timeout}s",
            )
            query.drop()
        if chosen is not None:
            self.m_limiter_wait.labels(op="sample").observe(now - chosen[1])
        return chosen

    def _reply_err(self, query: zenoh.Query, reason: str, detail: str) -> None:
        with contextlib.suppress(Exception):  # the querier may be gone
            query.reply_err(
                ErrorReply(self.run, reason, detail[: self.limits.max_text_len]).encode()
            )

    def _serve(self, query: zenoh.Query, t0: float, req: SampleRequest, _deadline=None) -> None:
        """Gather and send the batch of a request the limiter has let through (recorded)."""
        timing: dict[str, float] = {}
        holder: dict[str, Any] = {}

        def into(shapes: dict, n_demo: int) -> dict[str, np.ndarray]:
            layout = Batch.layout(self.run, req.kind, req.request_id, shapes, n_demo)
            holder["buf"] = buf = self._buffers.take(layout.nbytes)
            return layout.fill(buf)

        got = self._gather(req.kind, req.batch_size, into, timing)
        if isinstance(got, ErrorReply):
            if "buf" in holder:
                self._buffers.give(holder["buf"])
            self._reject(got.reason)
            self._reply_err(query, got.reason, got.detail)
            return
        buf = holder["buf"]
        t2, c2 = time.perf_counter(), time.thread_time()
        try:
            zbytes = self._payload.zbytes(buf)  # copies buf: it can be reused at once
        finally:
            self._buffers.give(buf)
        t3 = time.perf_counter()
        self.stage_seconds["payload_cpu"] += time.thread_time() - c2
        query.reply(keys.sample(self.run), zbytes)
        t4 = time.perf_counter()
        self.m_samples.labels(kind=req.kind).inc()
        self.m_windows.inc(req.batch_size)
        self.m_sample.labels(kind=req.kind).observe(t4 - t0)
        for stage, dt in (("gather", timing["gather"]), ("payload", t3 - t2), ("reply", t4 - t3)):
            self.m_stage.labels(stage=stage).observe(dt)
            self.stage_seconds[stage] += dt
        self.stage_seconds["batches"] += 1

    def sample_arrays(
        self, kind: str, batch_size: int, timeout: float
    ) -> dict[str, np.ndarray] | ErrorReply:
        """A batch honouring the rate limiter (fresh arrays), or an ErrorReply saying why not."""
        if batch_size > self.limiter.max_sample:
            return ErrorReply(self.run, "rate_limited", f"{batch_size} windows can never be served")
        if not self.limiter.try_sample(batch_size, timeout):
            return ErrorReply(
                self.run, "rate_limited", f"limiter did not allow {batch_size} samples in {timeout}s"
            )
        return self._gather(kind, batch_size, None, {})

    def _gather(self, kind, batch_size, into, timing: dict) -> dict[str, np.ndarray] | ErrorReply:
        """Gather a batch the limiter has let through (`timing["gather"]`: seconds);
        `into(shapes, n_demo)` gives the arrays to fill (None: fresh arrays, with DEMO_WINDOWS
        set when the batch holds demonstrations). When the store cannot supply it, the
        recorded samples are taken back."""
        t1, c1 = time.perf_counter(), time.thread_time()
        try:
            n_demo = (self.demos.windows(batch_size, self.cfg.demo_ratio)
                      if self.demos is not None and kind in MODEL_KINDS else 0)
            out = None if into is None else into(self.store.batch_shapes(batch_size), n_demo)
            if kind == "misaligned":
                arrays = self.sampler.sample_misaligned(batch_size, out=out)
            elif n_demo:
                arrays = self._mixed(batch_size, n_demo, out)
                self.m_demo_windows.inc(n_demo)
            else:
                arrays = self.sampler.sample(batch_size, out=out)
        except NotEnoughData as e:
            self.limiter.unsample(batch_size)
            return ErrorReply(self.run, "insufficient_data", str(e))
        except BaseException:
            self.limiter.unsample(batch_size)
            raise
        timing["gather"] = time.perf_counter() - t1
        self.stage_seconds["gather_cpu"] += time.thread_time() - c1
        return arrays

    def _mixed(self, batch_size: int, n_demo: int, out) -> dict[str, np.ndarray]:
        """The first batch_size - n_demo windows online, the rest demonstrations (fresh
        arrays, `out` None, also say so under DEMO_WINDOWS; a layout's header holds it)."""
        n = batch_size - n_demo
        if out is None:
            online = self.sampler.sample(n)
            demo = self.demos.sampler.sample(n_demo)
            return {k: np.concatenate([online[k], demo[k]]) for k in online} | {
                DEMO_WINDOWS: n_demo}
        self.sampler.sample(n, out={k: v[:n] for k, v in out.items()})
        self.demos.sampler.sample(n_demo, out={k: v[n:] for k, v in out.items()})
        return out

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
