"""The replay's acceptance rules over its store, without a transport: whether a chunk of steps
is new and in order, a duplicate, early, or refused, and storing the ones admitted.

    table = ReplayTable(store, task="reach")
    admission = table.admit(chunk)          # no side effects on the store
    if admission.outcome == STORE:
        table.insert(chunk, admission)      # after the service's limiter and log, if any

A chunk is anything with the StepChunk fields (proto.messages.StepChunk): `actor_id`,
`chunk_seq`, `episode_id`, `first_step`, `num_steps`, `task`, `policy_version`, the first
frame (`rgb0`, `wrench0`, `contact0`) and the step arrays. The rules, in order:

1. a (actor, chunk_seq) already stored is a duplicate (`SeenChunks`: a bounded window of
   recent sequence numbers per actor);
2. a chunk of another task or action size is refused (`store_error`);
3. a chunk of an episode the store does not hold must start it (`first_step` 0), else it is
   refused (`unknown_episode`: the episode's start was evicted or never arrived);
4. a chunk that starts beyond the episode's stored length is early (`out_of_order`: a gap,
   the actor resends the missing chunk first; nothing is acked);
5. a chunk whose steps are all stored already is a duplicate (a resend older than the
   window of rule 1);
6. a chunk that overlaps the stored steps, or continues a finished episode, is refused
   (`overlap`).

What the service does around it (acks, the rate limiter, the segment log, metrics) is in
services/replay/server.py; docs/REPLAY.md lists the outcomes as actors see them.
"""

from __future__ import annotations

import heapq
from collections import OrderedDict
from dataclasses import dataclass

from vtt.replay.store import SequenceStore

STORE, DUPLICATE, EARLY, REFUSE = "store", "duplicate", "early", "refuse"


class _Window:
    __slots__ = ("heap", "seen")

    def __init__(self) -> None:
        self.seen: set[int] = set()
        self.heap: list[int] = []


class SeenChunks:
    """Per-actor memory of the chunk_seq values the replay has stored, bounded (rule 1).

    Actors resend only chunks that are still in their bounded outbox, so a window of the
    most recent `per_actor` sequence numbers per actor (and at most `max_actors` actors,
    least recently seen forgotten first) is enough; a resend older than the window is still
    caught by rule 5 (its steps are already stored)."""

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


@dataclass(frozen=True)
class Admission:
    outcome: str  # STORE, DUPLICATE, EARLY (retry in order) or REFUSE
    reason: str = ""  # EARLY and REFUSE: the proto reason (out_of_order, store_error, ...)
    new_episode: bool = False  # STORE: the chunk begins an episode the store does not hold
    detail: str = ""  # REFUSE store_error: what did not match, for the log


class ReplayTable:
    def __init__(self, store: SequenceStore, task: str | None = None,
                 seen: SeenChunks | None = None):
        self.store = store
        self.task = task  # None: chunks of any task with the store's action size
        self.seen = seen if seen is not None else SeenChunks()
        self.max_policy_version = 0  # newest weights version of a stored chunk

    def admit(self, chunk) -> Admission:
        """What to do with `chunk`; changes nothing."""
        actor, seq, k = chunk.actor_id, chunk.chunk_seq, chunk.num_steps
        if (actor, seq) in self.seen:
            return Admission(DUPLICATE)
        store = self.store
        if chunk.action.shape[1] != store.action_dim or (
            self.task is not None and chunk.task != self.task
        ):
            stored = f"task {self.task}" if self.task else "any task"
            return Admission(REFUSE, "store_error", detail=(
                f"chunk {actor}/{seq} of task {chunk.task}, action dim {chunk.action.shape[1]} "
                f"refused: this replay stores {stored}, action dim {store.action_dim}"))
        ep = (actor, chunk.episode_id)
        length = store.episode_length(ep)
        if length is None:
            if chunk.first_step != 0:
                return Admission(REFUSE, "unknown_episode")
            return Admission(STORE, new_episode=True)
        if chunk.first_step > length:
            return Admission(EARLY, "out_of_order")
        if chunk.first_step + k <= length:
            return Admission(DUPLICATE)
        if chunk.first_step < length or store.episode_finished(ep):
            return Admission(REFUSE, "overlap")
        return Admission(STORE)

    def insert(self, chunk, admission: Admission) -> None:
        """Store a chunk `admit` said STORE for (nothing may have reached the store between
        the two calls). The store's own refusals (UnknownEpisode, ValueError) propagate and
        leave the chunk unseen."""
        if admission.outcome != STORE:
            raise ValueError(f"insert of a chunk admitted as {admission.outcome!r}")
        store = self.store
        ep = (chunk.actor_id, chunk.episode_id)
        with store.lock:
            if admission.new_episode:
                store.begin_episode(ep, chunk.rgb0, chunk.wrench0, chunk.contact0)
            store.append(ep, chunk.rgb, chunk.wrench, chunk.contact, chunk.action,
                         chunk.reward, chunk.terminated, chunk.truncated)
        self.seen.add(chunk.actor_id, chunk.chunk_seq)
        self.max_policy_version = max(self.max_policy_version, chunk.policy_version)
