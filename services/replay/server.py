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

The batch path (see services/replay/payload.py): the windows are gathered straight into a
pooled buffer laid out as the encoded Batch (`Batch.layout`: no separate encoding pass), that
buffer is copied once into Zenoh shared memory (a same-host learner maps it; others get the
bytes over the link) and the buffer goes back to the pool for the next request.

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
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from proto import keys
from proto.codec import unpack_views
from proto.errors import REASONS, ProtocolError
from proto.limits import DEFAULT_LIMITS, Limits
from proto.messages import (
    MAX_RETRY_AFTER_S,
    SAMPLE_KINDS,
    Ack,
    Batch,
    ErrorReply,
    SampleRequest,
    Status,
    StepChunk,
)
from services.metrics import ServiceMetrics
from services.progress import PeerLog
from services.replay.ingest_queue import IngestQueue
from services.replay.payload import BufferPool, PayloadMaker
from vtt.replay import (
    NotEnoughData,
    RateLimiter,
    SegmentLog,
    SequenceStore,
    UnknownEpisode,
    WindowSampler,
)
from vtt.replay.table import DUPLICATE, EARLY, REFUSE, ReplayTable

log = logging.getLogger(__name__)

MiB = 1 << 20
STEP_BYTES = 3 * 84 * 84 + 64  # a rough encoded size of one step, for the default disk bound
_SAMPLE_POLL_S = 0.02  # a worker re-checks the waiting requests at least this often
_HELD_POLL_S = 0.05  # an insert held by the limiter looks for new arrivals this often
_SKIP_NACK = ("malformed", "oversized", "unknown_schema", "wrong_message", "key_mismatch")


@dataclass
class ReplayConfig:
    run: str = "default"
    replay_id: str = "replay"
    capacity_steps: int = 100_000  # memory bound: FIFO eviction of whole oldest episodes
    # What the store holds comes from here, never from the first chunk to arrive: the task
    # (its action size from vtt.envs.ACTION_DIMS; chunks of another task are refused) or an
    # explicit action_dim (any task; both: they must agree). One of the two is required.
    task: str | None = None
    action_dim: int | None = None
    seq_len: int = 8  # S: windows of S+1 frames
    data_dir: str | None = None  # persistence (segment log) when set
    segment_bytes: int = 64 * MiB
    max_disk_bytes: int | None = None  # default: twice the bytes of capacity_steps steps
    fsync: bool = True  # ack only after fsync (when persisting)
    min_size: int = 1  # steps inserted before any sample is served
    samples_per_insert: float = 0.0  # windows sampled per step inserted; 0 = no ratio limit
    error_buffer: float | None = None  # default: large enough that neither side deadlocks
    insert_wait_s: float = 0.25  # one bounded wait slice while inserts are rate limited
    # while inserts are rate limited, the chunks waiting are acked "held" with this
    # retry_after (seconds the actor waits before resending without further word), renewed
    # every held_retry_s / 3
    held_retry_s: float = 10.0
    ingest_queue: int = 1024  # chunks received, not yet processed ...
    ingest_queue_bytes: int = 256 * MiB  # ... and their bytes (at least the chunk byte limit)
    ingest_put_wait_s: float = 1.0  # a full queue holds the Zenoh callback this long, then
    # the chunk is dropped unacked and counted "busy" (the actor resends it)
    ingest_group: int = 64  # chunks processed per fsync
    sample_queue: int = 32  # sample queries waiting (then "busy")
    sample_threads: int = 2
    # Batches are sent from a shared-memory pool of this size when Zenoh allows it (a
    # receiver on the same host then maps them instead of reading them off a socket;
    # elsewhere Zenoh sends the bytes as usual). 0 turns it off.
    shm_pool_bytes: int = 256 * MiB
    seed: int = 0
    limits: Limits = field(default_factory=lambda: DEFAULT_LIMITS)

    def __post_init__(self) -> None:
        keys.check_id(self.run, "run")
        keys.check_id(self.replay_id, "replay_id")
        for name in (
            "capacity_steps",
            "seq_len",
            "min_size",
            "ingest_queue",
            "ingest_group",
            "sample_queue",
            "sample_threads",
            "segment_bytes",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ReplayConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.task is not None:
            from vtt.envs import ACTION_DIMS  # a dict: importing vtt.envs loads no env

            keys.check_id(self.task, "task")
            if self.task not in ACTION_DIMS:
                raise ValueError(
                    f"ReplayConfig.task {self.task!r} is not a known task ({sorted(ACTION_DIMS)});"
                    " give action_dim instead"
                )
            if self.action_dim is not None and int(self.action_dim) != ACTION_DIMS[self.task]:
                raise ValueError(
                    f"ReplayConfig.action_dim {self.action_dim} differs from task "
                    f"{self.task!r}'s {ACTION_DIMS[self.task]}"
                )
            self.action_dim = ACTION_DIMS[self.task]
        if self.action_dim is None:
            raise ValueError(
                "ReplayConfig needs the task or the action_dim of what it stores "
                "(it never takes them from the first chunk to arrive)"
            )
        if not 1 <= int(self.action_dim) <= self.limits.max_action_dim:
            raise ValueError(
                f"ReplayConfig.action_dim must be in 1..{self.limits.max_action_dim}, "
                f"got {self.action_dim}"
            )
        self.action_dim = int(self.action_dim)
        if not 0 < float(self.held_retry_s) <= MAX_RETRY_AFTER_S:
            raise ValueError(
                f"ReplayConfig.held_retry_s must be in (0, {MAX_RETRY_AFTER_S}], "
                f"got {self.held_retry_s}"
            )
        if int(self.ingest_queue_bytes) < self.limits.max_chunk_bytes:
            raise ValueError(
                f"ReplayConfig.ingest_queue_bytes ({self.ingest_queue_bytes}) must be at least "
                f"the chunk byte limit ({self.limits.max_chunk_bytes})"
            )
        if int(self.shm_pool_bytes) < 0:
            raise ValueError(
                f"ReplayConfig.shm_pool_bytes must be >= 0 (0: off), got {self.shm_pool_bytes}"
            )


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
        self._sample_q: queue.Queue = queue.Queue(maxsize=config.sample_queue)
        self._waiting: list[tuple] = []  # (query, t0, request, deadline) waiting on the limiter
        self._wait_lock = threading.Lock()
        self._buffers = BufferPool(keep=config.sample_threads + 1)
        self._payload = PayloadMaker(config.shm_pool_bytes)
        # wall seconds per stage of serving batches (and thread CPU seconds), summed
        self.stage_seconds = dict.fromkeys(
            ("gather", "payload", "reply", "gather_cpu", "payload_cpu", "batches"), 0.0
        )
        self._stop = threading.Event()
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
        self.m_samples = m.counter("samples_served", "batches served, by kind", ["kind"],
                                   known={"kind": SAMPLE_KINDS})
        self.m_windows = m.counter("windows_served", "windows served in batches")
        self.m_reloaded = m.counter(
            "chunks_reloaded", "chunks restored from the segment log at start"
        )
        self.m_limiter_wait = m.histogram(
            "limiter_wait", "seconds", "time spent waiting on the rate limiter", ["op"]
        )
        self.m_ingest = m.histogram("ingest_latency", "seconds", "chunk received -> ack published")
        self.m_stage = m.histogram(
            "sample_stage",
            "seconds",
            "one stage of serving a batch: gather (limiter wait excluded), payload, reply",
            ["stage"],
        )
        self.m_sample = m.histogram(
            "sample_latency", "seconds", "query received -> batch replied", ["kind"]
        )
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
        self._entities.append(s.declare_queryable(keys.sample(run), self._on_sample_query))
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
                threading.Thread(target=self._sample_loop, name=f"replay-sample-{i}", daemon=True)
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
        with self._wait_lock:
            waiting, self._waiting[:] = list(self._waiting), []
        for w in waiting:  # requests still waiting for the limiter: say so, then finalise
            self._reply_err(w[0], "busy", "the replay is shutting down")
            with contextlib.suppress(Exception):
                w[0].drop()
        for p in self._ack_pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self._ack_pubs.clear()
        if self.segment_log is not None:
            self.segment_log.close()
        self._payload.close()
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

    def _on_sample_query(self, query: zenoh.Query) -> None:
        try:
            if self._sample_q.qsize() + len(self._waiting) >= self.cfg.sample_queue:
                raise queue.Full
            self._sample_q.put_nowait((query, time.perf_counter()))
        except queue.Full:
            self._reject("busy")
            self._reply_err(
                query, "busy", f"{self.cfg.sample_queue} sample requests already queued"
            )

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
            "max_policy_version": self.table.max_policy_version,
            "limiter_inserts": int(lim["inserts"]),
            "limiter_samples": int(lim["samples"]),
            "limiter_min_size": self.limiter.min_size,
            "limiter_samples_per_insert": self.limiter.samples_per_insert,
            "inserts_blocked": self._insert_held,
            "batches_served": int(self.stage_seconds["batches"]),
            "batches_shm": self._payload.counts["shm"],
            "sample_gather_s": round(self.stage_seconds["gather"], 6),
            "sample_payload_s": round(self.stage_seconds["payload"], 6),
            "sample_reply_s": round(self.stage_seconds["reply"], 6),
            "sample_gather_cpu_s": round(self.stage_seconds["gather_cpu"], 6),
            "sample_payload_cpu_s": round(self.stage_seconds["payload_cpu"], 6),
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
            except (OSError, ValueError) as e:
                log.error("replay log write failed: %s", e)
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

    # ------------------------------------------------------------------ sampling
    # A request never holds anything another request needs while it waits for the rate
    # limiter: waiting requests sit in `_waiting` (no thread, no lock held for them), and a
    # worker serves the first one the limiter allows (`try_sample(n, 0)`: check and record
    # in one step), polling the limiter in short slices while none can go. A request that
    # can never be served (more windows than the limiter can ever allow at once) fails at
    # once with "rate_limited" and says why; one that waits past its timeout too.
    def _sample_loop(self) -> None:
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

        def into(shapes: dict) -> dict[str, np.ndarray]:
            layout = Batch.layout(self.run, req.kind, req.request_id, shapes)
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
        `into(shapes)` gives the arrays to fill (None: fresh arrays). When the store cannot
        supply it, the recorded samples are taken back."""
        t1, c1 = time.perf_counter(), time.thread_time()
        try:
            out = None if into is None else into(self.store.batch_shapes(batch_size))
            if kind == "misaligned":
                arrays = self.sampler.sample_misaligned(batch_size, out=out)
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
