"""Per-actor memory of the chunk_seq values the replay has stored, bounded.

The replay drops a chunk whose (actor_id, chunk_seq) it has stored before and re-acks it.
Actors resend only chunks that are still in their bounded outbox, so a window of the most
recent `per_actor` sequence numbers per actor (and at most `max_actors` actors, least
recently seen forgotten first) is enough; a resend older than the window is still caught
by the episode-length check of `vtt.replay.table` (its steps are already stored).
"""

from __future__ import annotations

import heapq
from collections import OrderedDict


class _Window:
    __slots__ = ("heap", "seen")

    def __init__(self) -> None:
        self.seen: set[int] = set()
        self.heap: list[int] = []


class SeenChunks:
    def __init__(self, per_actor: int = 65536, max_actors: int = 4096):
        if per_actor < 1 or max_actors < 1:
            raise ValueError("per_actor and max_actors must be >= 1")
        self.per_actor = per_actor
        self.max_actors = max_actors
        self._actors: OrderedDict[str, _Window] = OrderedDict()

    def __contains__(self, key: tuple[str, int]) -> bool:
        actor, seq = key
        w = self._actors.get(actor)
        return w is not None and seq in w.seen

    def add(self, actor: str, seq: int) -> None:
        w = self._actors.get(actor)
        if w is None:
            w = self._actors[actor] = _Window()
            if len(self._actors) > self.max_actors:
                self._actors.popitem(last=False)
        else:
            self._actors.move_to_end(actor)
        if seq in w.seen:
            return
        w.seen.add(seq)
        heapq.heappush(w.heap, seq)
        if len(w.heap) > self.per_actor:
            w.seen.discard(heapq.heappop(w.heap))

    def __len__(self) -> int:
        return sum(len(w.seen) for w in self._actors.values())
