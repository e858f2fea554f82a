"""A replay whose rate limiter holds inserts tells the actor it holds its chunks (`held`
acks), and a real actor (reach env, tiny policy) backs off without resending: no resend
storm, no duplicates; once the limiter lets go, every step is stored exactly once."""

from __future__ import annotations

import threading
import time

from replay_probe import RUN

from services.actor.actor import Actor
from services.actor.config import ActorConfig
from services.builder import agent_config
from services.replay.synthetic import ChunkMaker


def test_actor_does_not_resend_chunks_the_limiter_holds(make_replay, sessions):
    # spi 1, error buffer 8: after ~9 steps no insert passes until samples are drawn, and no
    # learner draws any here
    srv = make_replay(min_size=1, samples_per_insert=1.0, error_buffer=8.0, held_retry_s=1.5)
    actor = Actor(sessions[1], ActorConfig(
        run=RUN, actor_id="a1", task="reach", num_envs=1, chunk_steps=4, outbox_capacity=4,
        resend_after_s=1.5, env_overrides={"max_episode_steps": 20}),
        agent_config("tiny", "vtt", "reach"))
    stop = threading.Event()
    t = threading.Thread(target=lambda: actor.run(stop, max_steps=400))
    try:
        # the first chunk may go out before the routes are up: let it be stored first
        actor.start()
        t.start()
        deadline = time.monotonic() + 30
        while not srv.status_fields()["inserts_blocked"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.status_fields()["inserts_blocked"]
        resends0, dup0 = actor.outbox.resends, srv.counts["duplicate"]
        time.sleep(4.5)  # 3 x held_retry_s and resend_after_s: the hold is renewed
        assert len(actor.outbox) == 4, "the outbox should be full (backpressure)"
        assert actor.outbox.resends == resends0, (
            "the actor resent chunks the replay holds", getattr(actor.outbox, "holds", None))
        assert srv.counts["duplicate"] == dup0
        assert actor.outbox.holds >= 4
        # Stopped while blocked on the full outbox: the chunk it was sending is held over
        # capacity, not dropped, and the rest of the episode is flushed (all steps taken
        # reach the replay once a learner catches up and inserts pass again).
        stop.set()
        t.join(30)
        assert not t.is_alive()
        srv.limiter.close()
        assert actor.outbox.wait_empty(20), actor.outbox.pending()
        assert srv.store.num_steps == actor.steps
        assert srv.counts["duplicate"] == dup0
    finally:
        stop.set()
        t.join(10)
        actor.close()


def test_a_held_chunk_is_resent_once_the_hold_runs_out(make_replay, probe):
    """The hold is a promise renewed by the replay: when the replay stops renewing it (it
    died), the outbox resends after retry_after."""
    from services.actor.outbox import Outbox

    box = Outbox(capacity=4, resend_after_s=0.2)
    c = ChunkMaker(RUN, "a1").chunk(0, 0, 2)
    box.put(c.chunk_seq, c.encode())
    now = time.monotonic()
    assert box.hold(c.chunk_seq, 1.0, now=now)
    assert box.due(now + 0.9) == []
    assert [s for s, _ in box.due(now + 1.01)] == [c.chunk_seq]
    assert not box.hold(12345, 1.0)  # a hold for a chunk acked already is ignored
