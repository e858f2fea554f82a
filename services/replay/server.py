"""The replay service: ingest StepChunks, ack them, persist them, serve training batches.

    server = ReplayServer(session, ReplayConfig(run="r1", capacity_steps=100_000))
    server.start()     # reloads the segment log (if data_dir), then subscribes and serves
    ...
    server.close()

Works on any zenoh.Session: its own process (`vtt replay`) or inside local mode's one
in-process session. Threads: Zenoh callbacks only enqueue; one ingest thread decodes,
dedupes, stores, logs and acks (in small groups sharing one fsync); `sample_threads` threads
answer sample queries. A query waiting for the rate limiter holds no thread and no lock: it
waits in a list that the workers re-check (a query the limiter can never allow, or one past
its timeout, is answered "rate_limited" with the reason); the gather holds the store's lock.

The ingest path is services/replay/ingest.py (`ChunkIngest`, a base of this class). The
batch path is services/replay/serving.py (`BatchServer`): the windows are gathered straight
into a pooled buffer laid out as the encoded Batch (services/replay/serving.py), that buffer
is sent as the reply (copied into Zenoh shared memory only when `shm_pool_bytes` > 0, off by
default) and goes back to the pool for the next request. The configuration is
services/replay/config.py.

Chunk outcomes (see proto/README.md, docs/REPLAY.md): stored -> Ack "stored"; already
stored -> Ack "duplicate" (nothing stored); either only once every record logged so far is
fsynced (when persistence is on); waiting on the rate limiter -> Ack "held" with
retry_after (renewed; the actor does not resend), then the final ack; first_step beyond the
episode's stored length -> no ack (the actor resends in order); anything else the replay
refuses -> Ack "rejected" with the reason, when actor id and chunk_seq can be read. Each
chunk is handled on its own: one bad chunk never affects another. Every refusal is counted
in `vtt_replay_rejected_total{reason}`; payloads over the chunk byte limit are refused in
the subscriber callback, before they are copied or queued.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from typing import Any

import numpy as np
import zenoh

from proto import keys
from proto.errors import REASONS
from proto.messages import ErrorReply, Status
from services.metrics import ServiceMetrics
from services.progress import PeerLog
from services.replay.config import ReplayConfig
from services.replay.ingest import ChunkIngest, IngestQueue
from services.replay.serving import BatchServer
from vtt.replay import RateLimiter, SegmentLog, SequenceStore, WindowSampler
from vtt.replay.table import ReplayTable
from vtt.spec import IMAGE_SHAPE

log = logging.getLogger(__name__)

STEP_BYTES = math.prod(IMAGE_SHAPE) + 64  # a rough encoded size of one step: the disk bound


class ReplayServer(ChunkIngest):
    def __init__(
        self, session: zenoh.Session, config: ReplayConfig, metrics: ServiceMetrics | None = None
    ):
        self.session = session
        self.cfg = config
        self.run = config.run
        self.limits = config.limits
        self.metrics = metrics or ServiceMetrics("replay")
        self._make_metrics()
        self.store = SequenceStore(
            config.capacity_steps, config.action_dim, config.seq_len,
            tuple(self.limits.image_shape),
        )
        self.sampler = WindowSampler(self.store, config.seq_len, config.seed)
        self.table = ReplayTable(self.store, config.task)  # what is admitted, and storing it
        spi = config.samples_per_insert or 0.0
        eb = config.error_buffer
        if spi > 0 and eb is None:
            eb = max(
                1.0, spi, (spi * self.limits.max_chunk_steps + self.limits.max_batch_size) / 2 + 1
            )
        self.limiter = RateLimiter(config.min_size, spi or None, eb)
        self._insert_held = False
        self._unsynced = False  # records appended to the log since its last fsync
        self._held_sent: dict[tuple[str, int], float] = {}  # chunk -> when last acked held
        self._queued_ids: dict = {}  # (key, arrival time) of a queued chunk -> its ids
        self._held_puts, self._held_due = -1, 0.0  # queue puts / time at the last held scan
        self.segment_log: SegmentLog | None = None
        if config.data_dir:
            max_disk = config.max_disk_bytes or max(
                2 * config.capacity_steps * STEP_BYTES, 2 * config.segment_bytes
            )
            self.segment_log = SegmentLog(config.data_dir, config.segment_bytes, max_disk)
        self._ingest_q = IngestQueue(config.ingest_queue, config.ingest_queue_bytes)
        self._stop = threading.Event()
        self.demos = None
        if config.demos:
            from services.replay.demo_store import DemoStore

            self.demos = DemoStore.load(config.demos, config.task, config.action_dim,
                                        config.seq_len, tuple(self.limits.image_shape),
                                        config.seed + 1)
            log.info("replay: %d demonstration episodes (%d windows) from %s, %.0f%% of every "
                     "model and SAC batch", self.demos.summary["episodes"],
                     self.demos.summary["windows"], config.demos, 100 * config.demo_ratio)
        self.serving = BatchServer(config, self.store, self.sampler, self.limiter,
                                   self.metrics, self.m_limiter_wait, self._reject, self._stop,
                                   demos=self.demos)
        self._threads: list[threading.Thread] = []
        self._entities: list[Any] = []
        self._ack_pubs: dict[str, zenoh.Publisher] = {}
        self._actors_alive = PeerLog("actor", log)  # liveliness: joins and leaves are logged
        self.counts = {
            "stored": 0,
            "duplicate": 0,
            "rejected": 0,
            "reloaded": 0,
            "reload_skipped": 0,
        }
        self.disk_error = ""  # the last append's failure; "" while the log writes
        self.started = False

    # ------------------------------------------------------------------ metrics
    def _make_metrics(self) -> None:
        m = self.metrics
        self.m_steps = m.counter("steps_inserted", "steps stored in the replay")
        self.m_chunks = m.counter("chunks_inserted", "chunks stored in the replay")
        self.m_held = m.counter(
            "chunks_held", "held acks sent: chunks waiting on the rate limiter (no resend)"
        )
        self.m_dedup = m.counter(
            "chunks_deduplicated", "chunks received again and re-acked, not stored"
        )
        self.m_rejected = m.counter("rejected", "chunks or requests refused, by reason", ["reason"],
                                    known={"reason": REASONS})
        self.m_reloaded = m.counter(
            "chunks_reloaded", "chunks restored from the segment log at start"
        )
        self.m_limiter_wait = m.histogram(
            "limiter_wait", "seconds", "time spent waiting on the rate limiter", ["op"]
        )
        self.m_ingest = m.histogram("ingest_latency", "seconds", "chunk received -> ack published")
        m.gauge("size", "steps", "steps resident").set_function(
            lambda: self.store.num_steps if self.store else 0
        )
        m.gauge("size", "episodes", "episodes resident").set_function(
            lambda: self.store.num_episodes if self.store else 0
        )
        m.gauge("size", "windows", "windows available to sample").set_function(
            lambda: self.store.num_windows if self.store else 0
        )
        m.gauge("memory", "bytes", "bytes of the store's arrays").set_function(
            lambda: self.store.nbytes if self.store else 0
        )
        self.m_disk_ok = m.gauge("disk_writable", None, "1 while the segment log's last "
                                 "append reached the disk, 0 after one failed (disk full)")
        self.m_disk_ok.set(1)
        m.gauge("disk", "bytes", "bytes of the segment log on disk").set_function(
            lambda: self.segment_log.nbytes_on_disk if self.segment_log else 0
        )
        m.gauge("ingest_queue", "bytes", "bytes of chunks received, not yet ingested").set_function(
            lambda: self._ingest_q.nbytes
        )
        m.gauge("ingest_queue", "chunks", "chunks received, not yet ingested").set_function(
            lambda: len(self._ingest_q)
        )
        m.gauge("actors_alive", "actors", "actors with a liveliness token").set_function(
            lambda: len(self._actors_alive)
        )

    def _disk_ok(self, error: str) -> None:
        """Record whether the last append reached the disk ("" when it did); a full disk
        refuses chunks (unacked: the actors resend) and the store serves from memory."""
        if error and not self.disk_error:
            log.error("replay log write failed: %s; refusing chunks (disk_error) until it "
                      "writes again, serving samples from memory", error)
        elif not error and self.disk_error:
            log.warning("replay log writes again after: %s", self.disk_error)
        self.disk_error = error
        self.m_disk_ok.set(0 if error else 1)

    def _reject(self, reason: str) -> None:
        self.counts["rejected"] += 1
        self.m_rejected.labels(reason=reason).inc()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ReplayServer:
        if self.started:
            return self
        if self.segment_log is not None:
            self._reload()
        s, run, rid = self.session, self.run, self.cfg.replay_id
        self._entities.append(s.declare_subscriber(keys.chunks_all(run), self._on_chunk))
        self._entities.append(s.declare_queryable(keys.sample(run), self.serving.on_query))
        self._entities.append(
            s.declare_queryable(keys.status(run, "replay", rid), self._on_status_query)
        )
        self._entities.append(
            s.liveliness().declare_subscriber(
                keys.alive_all(run, "actor"), self._on_alive, history=True
            )
        )
        self._entities.append(s.liveliness().declare_token(keys.alive(run, "replay", rid)))
        self._threads.append(
            threading.Thread(target=self._ingest_loop, name="replay-ingest", daemon=True)
        )
        for i in range(self.cfg.sample_threads):
            self._threads.append(
                threading.Thread(target=self.serving.loop, name=f"replay-sample-{i}", daemon=True)
            )
        for t in self._threads:
            t.start()
        self.started = True
        log.info(
            "replay %s/%s serving (%d steps reloaded)",
            run,
            rid,
            self.store.num_steps if self.store else 0,
        )
        return self

    def close(self) -> None:
        self._stop.set()
        self.limiter.close()
        for e in reversed(self._entities):
            with contextlib.suppress(Exception):  # the session may already be closed
                e.undeclare()
        self._entities.clear()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        for p in self._ack_pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self._ack_pubs.clear()
        if self.segment_log is not None:
            self.segment_log.close()
        self.serving.close()
        self.started = False

    def __enter__(self) -> ReplayServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ zenoh callbacks
    def _on_chunk(self, sample: zenoh.Sample) -> None:
        n = len(sample.payload)
        if n > self.limits.max_chunk_bytes:  # refused before it is copied or queued
            self._reject("oversized")
            return
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.perf_counter())
        # a full queue holds this callback (backpressure) for a bounded time, then the chunk
        # is left unacked for the actor to resend
        queued = self._ingest_q.put(item, n, self.cfg.ingest_put_wait_s, self._stop)
        if not queued and not self._stop.is_set():
            self._reject("busy")

    def _on_status_query(self, query: zenoh.Query) -> None:
        st = Status(self.run, "replay", self.cfg.replay_id, time.time(), self.status_fields())
        query.reply(keys.status(self.run, "replay", self.cfg.replay_id), st.encode())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._actors_alive.update(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def status_fields(self) -> dict[str, int | float | str | bool]:
        st = self.store
        lim = self.limiter.state()
        return {
            "task": self.cfg.task or "",
            "action_dim": st.action_dim,
            "steps": st.num_steps if st else 0,
            "episodes": st.num_episodes if st else 0,
            "windows": st.num_windows if st else 0,
            "steps_inserted": st.steps_inserted if st else 0,
            "chunks_stored": self.counts["stored"],
            "chunks_duplicate": self.counts["duplicate"],
            "chunks_rejected": self.counts["rejected"],
            "chunks_reloaded": self.counts["reloaded"],
            "reload_skipped": self.counts["reload_skipped"],
            "actors_alive": len(self._actors_alive),
            "memory_bytes": st.nbytes if st else 0,
            "disk_bytes": self.segment_log.nbytes_on_disk if self.segment_log else 0,
            "disk_error": self.disk_error,
            "max_policy_version": self.table.max_policy_version,
            "demo_windows": self.demos.summary["windows"] if self.demos else 0,
            "limiter_inserts": int(lim["inserts"]),
            "limiter_samples": int(lim["samples"]),
            "limiter_min_size": self.limiter.min_size,
            "limiter_samples_per_insert": self.limiter.samples_per_insert,
            "inserts_blocked": self._insert_held,
            **self.serving.status_fields(),
        }

    @property
    def actors_alive(self) -> int:
        return len(self._actors_alive)

    def sample_arrays(
        self, kind: str, batch_size: int, timeout: float
    ) -> dict[str, np.ndarray] | ErrorReply:
        """A batch honouring the rate limiter (fresh arrays), or an ErrorReply saying why not."""
        return self.serving.sample_arrays(kind, batch_size, timeout)
