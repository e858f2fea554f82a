"""The replay server's ingest half: the queue of received chunks (`IngestQueue`); one thread
that takes them in small groups, decodes, dedupes and admits each on its own, holds it while
the rate limiter waits for the learner, logs it (one fsync per group) and acks it; and the
reload of the segment log on start.

`ChunkIngest` is a base of `ReplayServer` (services/replay/server.py), which owns the state
it works on: the ingest queue, the table, the limiter, the segment log, counts and metrics.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from typing import Any

import zenoh

from proto import keys
from proto.codec import unpack_views
from proto.errors import ProtocolError
from proto.messages import Ack, StepChunk
from vtt.replay import UnknownEpisode
from vtt.replay.table import DUPLICATE, EARLY, REFUSE

log = logging.getLogger("services.replay.server")

_HELD_POLL_S = 0.05  # an insert held by the limiter looks for new arrivals this often
_SKIP_NACK = ("malformed", "oversized", "unknown_schema", "wrong_message", "key_mismatch")


class IngestQueue:
    """The replay's queue of received chunks not yet ingested, bounded in chunks AND in bytes.

    The Zenoh callback puts (after refusing anything over the chunk byte limit, so no oversized
    payload is ever copied); the ingest thread takes. `put` waits while the queue is full (by
    count or by bytes) for at most `wait_s`, then gives up (the caller counts the chunk `busy`
    and does not ack it: the actor still holds it and resends it). A chunk always fits into an
    empty queue; with `max_bytes` at least the chunk byte limit (ReplayConfig checks it) the queue
    never holds more than `max_bytes` bytes. The wait is bounded because a
    callback that blocks stalls the Zenoh link it came on, and that link may also carry the
    sample queries that would release the rate limiter the ingest thread is waiting for."""

    def __init__(self, max_items: int, max_bytes: int):
        if max_items < 1 or max_bytes < 1:
            raise ValueError("max_items and max_bytes must be >= 1")
        self.max_items = int(max_items)
        self.max_bytes = int(max_bytes)
        self._items: deque[tuple[Any, int]] = deque()
        self._cond = threading.Condition()
        self.nbytes = 0  # bytes queued now
        self.peak_bytes = 0  # most bytes ever queued at once
        self.puts = 0  # items ever queued

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: Any, nbytes: int, wait_s: float, stop: threading.Event | None = None
            ) -> bool:
        """Queue `item` of `nbytes`; False if it did not fit within `wait_s` (or on stop)."""
        deadline = time.monotonic() + wait_s
        with self._cond:
            while self._items and (
                len(self._items) >= self.max_items or self.nbytes + nbytes > self.max_bytes
            ):
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._cond.wait(min(left, 0.1))
            self._items.append((item, nbytes))
            self.puts += 1
            self.nbytes += nbytes
            self.peak_bytes = max(self.peak_bytes, self.nbytes)
            self._cond.notify_all()
            return True

    def get(self, timeout: float | None = None) -> Any:
        """The oldest item; queue.Empty after `timeout` (None: do not wait)."""
        with self._cond:
            if not self._items:
                if timeout is not None:
                    self._cond.wait_for(lambda: bool(self._items), timeout)
                if not self._items:
                    raise queue.Empty
            item, n = self._items.popleft()
            self.nbytes -= n
            self._cond.notify_all()
            return item

    def get_nowait(self) -> Any:
        return self.get(None)

    def snapshot(self) -> list[Any]:
        """The items queued now, oldest first (they stay queued)."""
        with self._cond:
            return [item for item, _ in self._items]


class ChunkIngest:
    """The ingest methods of `ReplayServer` (see the module docstring)."""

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
