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

The batch path is services/replay/serving.py (`BatchServer`): the windows are gathered
straight into a pooled buffer laid out as the encoded Batch (services/replay/payload.py), that
buffer is copied once into Zenoh shared memory (a same-host learner maps it; others get the
bytes over the link) and the buffer goes back to the pool for the next request. The
configuration is services/replay/config.py.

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
import queue
import threading
import time
from typing import Any

import numpy as np
import zenoh

from proto import keys
from proto.codec import unpack_views
from proto.errors import REASONS, ProtocolError
from proto.messages import Ack, ErrorReply, Status, StepChunk
from services.metrics import ServiceMetrics
from services.progress import PeerLog
from services.replay.config import ReplayConfig
from services.replay.ingest_queue import IngestQueue
from services.replay.serving import BatchServer
from vtt.replay import RateLimiter, SegmentLog, SequenceStore, UnknownEpisode, WindowSampler
from vtt.replay.table import DUPLICATE, EARLY, REFUSE, ReplayTable
from vtt.spec import IMAGE_SHAPE

log = logging.getLogger(__name__)

STEP_BYTES = math.prod(IMAGE_SHAPE) + 64  # a rough encoded size of one step: the disk bound
_HELD_POLL_S = 0.05  # an insert held by the limiter looks for new arrivals this often
_SKIP_NACK = ("malformed", "oversized", "unknown_schema", "wrong_message", "key_mismatch")


class ReplayServer:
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

    # ------------------------------------------------------------------ ingest
    def _ingest_loop(self) -> None:
        while not self._stop.is_set():
            try:
                first = self._ingest_q.get(timeout=0.1)
            except queue.Empty:
                continue
            group = [first]
            while len(group) < self.cfg.ingest_group:
                try:
                    group.append(self._ingest_q.get_nowait())
                except queue.Empty:
                    break
            try:
                self._ingest_group(group)
            except Exception:  # never let one bad group stop the service
                log.exception("replay ingest failed on a group of %d chunks", len(group))

    def _ingest_group(self, group: list[tuple[str, bytes, float]]) -> None:
        """Each chunk on its own: whatever one chunk raises, the others are stored and acked."""
        pending: list[tuple[Ack, float]] = []
        logged = False
        for key, payload, t0 in group:
            try:
                ack, wrote = self._ingest_one(key, payload, pending)
            except Exception:  # a defect of ours, not of the chunk's encoding: count it, go on
                log.exception("replay ingest failed on one chunk from %s", key)
                self._reject("store_error")
                ids = self._salvage_ids(key, payload)
                ack, wrote = (self._nack(*ids, "store_error") if ids else None), True
            logged |= wrote
            if ack is not None:
                pending.append((ack, t0))
        self._commit(pending, logged)

    def _commit(self, pending: list[tuple[Ack, float]], logged: bool) -> None:
        """Make everything logged so far durable, then publish the acks (in arrival order).

        Any ack (`stored` or `duplicate`) waits for the fsync of every record appended before
        it, so a `duplicate` never acknowledges a chunk whose record is not on disk yet (its
        first ack may have been lost to a failed fsync). When the fsync fails, no ack goes
        out: the actors resend, and the next commit tries the fsync again."""
        if self.segment_log is not None and self._unsynced and (logged or pending):
            try:
                self.segment_log.flush(sync=self.cfg.fsync)
                self._unsynced = False
            except (OSError, ValueError) as e:
                log.error("replay log flush failed (%d acks withheld): %s", len(pending), e)
                self._disk_ok(str(e))
                for _ in pending:
                    self._reject("disk_error")
                pending.clear()
                return
        for ack, t0 in pending:
            self._publish_ack(ack)
            self._held_sent.pop((ack.actor_id, ack.chunk_seq), None)
            self.m_ingest.observe(time.perf_counter() - t0)
        pending.clear()

    def _publish_ack(self, ack: Ack) -> None:
        pub = self._ack_pubs.get(ack.actor_id)
        if pub is None:
            if len(self._ack_pubs) >= 4096:
                self._ack_pubs.pop(next(iter(self._ack_pubs))).undeclare()
            pub = self.session.declare_publisher(
                keys.acks(self.run, ack.actor_id),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            self._ack_pubs[ack.actor_id] = pub
        pub.put(ack.encode())

    def _nack(self, actor_id: str, seq: int, reason: str) -> Ack:
        return Ack(self.run, actor_id, seq, "rejected", reason, self.cfg.replay_id)

    def _decode_chunk(self, key: str | None, payload: bytes) -> StepChunk:
        chunk = StepChunk.decode(payload, self.limits, run=self.run)
        if key is not None:
            pk = keys.parse(key)
            if pk.kind != "chunks" or pk.id != chunk.actor_id:
                raise ProtocolError(
                    "key_mismatch", f"chunk of {chunk.actor_id!r} published on {key!r}"
                )
        return chunk

    def _salvage_ids(self, key: str | None, payload: bytes) -> tuple[str, int] | None:
        """(actor_id, chunk_seq) of a chunk not (yet) decoded, when they can be trusted (the
        actor id matches the key): for a nack, or a held ack. Copies no array data."""
        if key is None:
            return None
        try:
            obj = unpack_views(payload, self.limits.max_chunk_bytes)
            pk = keys.parse(key)
            actor, seq = obj.get("actor_id"), obj.get("chunk_seq")
            if (
                pk.kind == "chunks"
                and actor == pk.id
                and type(seq) is int
                and 0 <= seq <= self.limits.max_chunk_seq
            ):
                return actor, seq
        except Exception:
            return None
        return None

    def _ingest_one(
        self, key: str | None, payload: bytes, pending: list
    ) -> tuple[Ack | None, bool]:
        """Take one chunk; returns (ack to send or None, whether it was written to the log).

        `key` None means a reload from the segment log: no ack, no log write, no limiter wait.
        """
        reloading = key is None
        try:
            chunk = self._decode_chunk(key, payload)
        except ProtocolError as e:
            self._reject(e.reason)
            ids = None if e.reason in _SKIP_NACK else self._salvage_ids(key, payload)
            return (self._nack(*ids, e.reason) if ids else None), False
        actor, seq, k = chunk.actor_id, chunk.chunk_seq, chunk.num_steps
        admission = self.table.admit(chunk)
        if admission.outcome == DUPLICATE:
            return self._duplicate(chunk), False
        if admission.outcome == EARLY:  # a gap: the actor resends the missing chunk first
            self._reject(admission.reason)
            return None, False
        if admission.outcome == REFUSE:
            if admission.detail:
                log.warning("%s", admission.detail)
            self._reject(admission.reason)
            if reloading and admission.reason == "unknown_episode":
                self.table.seen.add(actor, seq)
                return None, False
            return self._nack(actor, seq, admission.reason), False

        if not reloading:
            self._wait_insert(k, pending, (actor, seq))
        wrote = False
        if self.segment_log is not None and not reloading:
            try:
                self._unsynced = True  # set first: a failed append may leave bytes behind
                self.segment_log.append(payload, sync=False)
                wrote = True
                self._disk_ok("")
            except (OSError, ValueError) as e:
                self._disk_ok(str(e))
                self._reject("disk_error")
                return None, False
        try:
            self.table.insert(chunk, admission)
        except (UnknownEpisode, ValueError) as e:
            log.warning("store refused chunk %s/%d: %s", actor, seq, e)
            self._reject("store_error")
            return (None if reloading else self._nack(actor, seq, "store_error")), wrote
        if reloading:
            self.limiter.insert(k)
        self.counts["stored"] += 1
        self.m_chunks.inc()
        self.m_steps.inc(k)
        return (
            None if reloading else Ack(self.run, actor, seq, "stored", "", self.cfg.replay_id)
        ), wrote

    def _send_held(self, blocked: tuple[str, int]) -> None:
        """Ack `held` the chunk the limiter holds and those queued behind it (not more often
        than every held_retry_s / 3 per chunk)."""
        now = time.monotonic()
        refresh = self.cfg.held_retry_s / 3
        puts = self._ingest_q.puts
        if puts == self._held_puts and now < self._held_due and blocked in self._held_sent:
            return  # nothing arrived and nothing is due: no need to look at the queue
        self._held_puts = puts
        ids_of: dict[tuple[str, float], tuple[str, int] | None] = {}
        targets = [blocked]
        for key, payload, t_in in self._ingest_q.snapshot():
            k = (key, t_in)
            ids = self._queued_ids[k] if k in self._queued_ids else self._salvage_ids(key, payload)
            ids_of[k] = ids
            if ids is not None:
                targets.append(ids)
        self._queued_ids = ids_of  # forget the chunks no longer queued
        for actor, seq in targets:
            last = self._held_sent.get((actor, seq))
            if last is not None and now - last < refresh:
                continue
            self._held_sent[(actor, seq)] = now
            self._publish_ack(Ack(self.run, actor, seq, "held", "", self.cfg.replay_id,
                                  retry_after=self.cfg.held_retry_s))
            self.m_held.inc()
        # the next renewal is due when the oldest of these was last acked held
        self._held_due = min(self._held_sent[t] for t in targets) + refresh
        if len(self._held_sent) > 2 * self.cfg.ingest_queue + 64:
            old = [i for i, t in self._held_sent.items() if now - t > 2 * self.cfg.held_retry_s]
            for i in old:
                del self._held_sent[i]

    def _duplicate(self, chunk: StepChunk) -> Ack:
        self.table.seen.add(chunk.actor_id, chunk.chunk_seq)
        self.counts["duplicate"] += 1
        self.m_dedup.inc()
        return Ack(self.run, chunk.actor_id, chunk.chunk_seq, "duplicate", "", self.cfg.replay_id)

    def _wait_insert(self, k: int, pending: list, ids: tuple[str, int]) -> None:
        """Record k inserted steps, waiting (in bounded slices) while the limiter says no.
        Meanwhile the chunk waiting and every chunk queued behind it are acked `held` (and
        again every held_retry_s / 3), so their actors do not resend them."""
        if self.limiter.try_insert(k, 0.0):
            return
        self._commit(pending, self.segment_log is not None)  # do not hold acks while blocked
        t0 = time.perf_counter()
        self._insert_held = True  # status: an insert waits on the limiter right now
        slice_s = min(self.cfg.insert_wait_s, _HELD_POLL_S)  # new arrivals hear soon
        try:
            while not self._stop.is_set():
                self._send_held(ids)
                if self.limiter.try_insert(k, slice_s):
                    break
        finally:
            self._insert_held = False
        if self._stop.is_set():
            self.limiter.insert(k)
        self.m_limiter_wait.labels(op="insert").observe(time.perf_counter() - t0)

    def _reload(self) -> None:
        t0 = time.perf_counter()
        n = 0
        for record in self.segment_log.records():
            before = self.counts["stored"]
            self._ingest_one(None, record, [])
            n += 1
            if self.counts["stored"] > before:
                self.counts["reloaded"] += 1
                self.m_reloaded.inc()
            else:
                self.counts["reload_skipped"] += 1
        self._consume_reloaded()
        log.info(
            "replay reloaded %d of %d logged chunks in %.2fs",
            self.counts["reloaded"],
            n,
            time.perf_counter() - t0,
        )

    def _consume_reloaded(self) -> None:
        """Count the reloaded steps as sampled at the ratio: the learner that trained on them
        before the restart drew those windows already. Without this a restarted replay would
        let its learner take `samples_per_insert` windows per reloaded step at once, with no
        new data (a burst of as many updates as the whole run had made)."""
        lim = self.limiter
        spi = lim.samples_per_insert
        if spi > 0 and lim.inserts > lim.min_size:
            lim.sample(int(spi * (lim.inserts - lim.min_size)))

    def sample_arrays(
        self, kind: str, batch_size: int, timeout: float
    ) -> dict[str, np.ndarray] | ErrorReply:
        """A batch honouring the rate limiter (fresh arrays), or an ErrorReply saying why not."""
        return self.serving.sample_arrays(kind, batch_size, timeout)
