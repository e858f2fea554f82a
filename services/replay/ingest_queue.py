"""The replay's queue of received chunks not yet ingested, bounded in chunks AND in bytes.

The Zenoh callback puts (after refusing anything over the chunk byte limit, so no oversized
payload is ever copied); the ingest thread takes. `put` waits while the queue is full (by
count or by bytes) for at most `wait_s`, then gives up (the caller counts the chunk `busy`
and does not ack it: the actor still holds it and resends it). A chunk always fits into an
empty queue; with `max_bytes` at least the chunk byte limit (ReplayConfig checks it) the queue
never holds more than `max_bytes` bytes. The wait is bounded because a
callback that blocks stalls the Zenoh link it came on, and that link may also carry the
sample queries that would release the rate limiter the ingest thread is waiting for.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Any


class IngestQueue:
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
