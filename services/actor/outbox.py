"""The actor's outbox: encoded chunks kept until the replay acknowledges them.

Invariant: every chunk handed to `put` is either acknowledged (`ack`) or still held here;
nothing is dropped. `put` blocks while the outbox holds `capacity` chunks, which pauses the
env loop (backpressure) instead of losing data. `due` returns the chunks whose last send is
older than `resend_after_s` (doubling for each resend of the same chunk, up to
`max_backoff` times), so a replay restart or a network cut is covered by resends; the
replay drops the duplicates this may cause by (actor_id, chunk_seq). A chunk the replay says
it holds (`hold(seq, retry_after)`, from a `held` ack: its insert waits on the replay's rate
limiter) is not resent until `retry_after` seconds pass without further word from the
replay (each `held` ack restarts that time), so a limiter that holds inserts causes no
resends; if the replay dies meanwhile, the resends start once the hold runs out. A replay
that nacks a chunk because it lacks the episode's earlier ones (it restarted, or came up after
they were sent) gets those resent at once (`expedite`), not after their backoff.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass


@dataclass
class _Entry:
    payload: bytes
    sent_at: float
    sends: int
    episode: int | None
    hold_until: float = 0.0  # the replay holds it: no resend before this (monotonic seconds)


class Outbox:
    """Bounded, thread-safe store of unacknowledged chunks keyed by chunk_seq."""

    def __init__(self, capacity: int = 256, resend_after_s: float = 2.0, max_backoff: int = 8):
        if capacity < 1:
            raise ValueError(f"outbox capacity must be >= 1, got {capacity}")
        if resend_after_s <= 0:
            raise ValueError(f"resend_after_s must be > 0, got {resend_after_s}")
        self.capacity = capacity
        self.resend_after_s = resend_after_s
        self.max_backoff = max(1, int(max_backoff))  # resend waits double, up to this factor
        self._entries: OrderedDict[int, _Entry] = OrderedDict()
        self._cond = threading.Condition()
        self.resends = 0  # chunks sent again after a timeout
        self.acked = 0  # chunks acknowledged
        self.blocked_s = 0.0  # seconds `put` waited for room (backpressure)
        self.holds = 0  # held acks taken

    def __len__(self) -> int:
        with self._cond:
            return len(self._entries)

    def put(
        self,
        seq: int,
        payload: bytes,
        stop: threading.Event | None = None,
        episode: int | None = None,
        force: bool = False,
    ) -> bool:
        """Hold `payload` under `seq`, waiting while full; False only if `stop` was set.
        `force` holds it at once, over capacity (a stopping actor's last chunks)."""
        t0 = time.monotonic()
        with self._cond:
            while not force and len(self._entries) >= self.capacity:
                if stop is not None and stop.is_set():
                    return False
                self._cond.wait(0.05)
            self._entries[seq] = _Entry(payload, time.monotonic(), 1, episode)
        self.blocked_s += time.monotonic() - t0
        return True

    def ack(self, seq: int) -> bool:
        """Forget `seq`; True if it was held (a repeated ack is harmless)."""
        with self._cond:
            found = self._entries.pop(seq, None) is not None
            if found:
                self.acked += 1
                self._cond.notify_all()
            return found

    def hold(self, seq: int, retry_after: float, now: float | None = None) -> bool:
        """The replay holds `seq`: no resend for `retry_after` seconds; True if it is held here."""
        now = time.monotonic() if now is None else now
        with self._cond:
            entry = self._entries.get(seq)
            if entry is None:  # acked already (a held ack may trail the final one)
                return False
            entry.hold_until = now + max(0.0, float(retry_after))
            entry.sent_at = now
            self.holds += 1
            return True

    def due(self, now: float | None = None) -> list[tuple[int, bytes]]:
        """Chunks to send again now (oldest first); marks them as sent."""
        now = time.monotonic() if now is None else now
        out = []
        with self._cond:
            for seq, entry in self._entries.items():
                if now < entry.hold_until:
                    continue
                wait = self.resend_after_s * min(2 ** (entry.sends - 1), self.max_backoff)
                if now - entry.sent_at >= wait:
                    entry.sent_at = now
                    entry.sends += 1
                    out.append((seq, entry.payload))
            self.resends += len(out)
        return out

    def episode_of(self, seq: int) -> int | None:
        with self._cond:
            entry = self._entries.get(seq)
            return None if entry is None else entry.episode

    def has_earlier(self, episode: int, seq: int) -> bool:
        """Whether a chunk of `episode` older than `seq` is still unacknowledged."""
        with self._cond:
            return any(e.episode == episode and s < seq for s, e in self._entries.items())

    def expedite(self, episode: int, seq: int) -> int:
        """The replay is up but lacks the chunks of `episode` before `seq` (it nacked `seq`
        as of an unknown episode): make those due now with their backoff reset, instead of
        after up to `max_backoff` resend periods. Returns how many."""
        with self._cond:
            earlier = [e for s, e in self._entries.items() if e.episode == episode and s < seq]
            for e in earlier:
                e.sends, e.sent_at, e.hold_until = 1, float("-inf"), 0.0
            return len(earlier)

    def drop_episode(self, episode: int) -> int:
        """Forget every chunk of `episode` (the replay cannot take them); returns how many."""
        with self._cond:
            gone = [s for s, e in self._entries.items() if e.episode == episode]
            for s in gone:
                del self._entries[s]
            if gone:
                self._cond.notify_all()
            return len(gone)

    def pending(self) -> list[int]:
        with self._cond:
            return list(self._entries)

    def wait_empty(self, timeout: float) -> bool:
        """Wait until every chunk is acknowledged; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._entries:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
            return True
