"""An actor against a real in-process replay over a real Zenoh session (no sockets): its
chunks are stored, backpressure holds, and what it sends matches the wire contract."""

from __future__ import annotations

import threading
import time

import pytest

from proto.messages import StepChunk
from services.actor.actor import Actor
from services.actor.config import ActorConfig
from services.builder import agent_config
from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from services.transport import open_session


def test_actor_chunks_are_stored_by_a_real_replay_and_backpressure_holds():
    """An actor with 2 envs, against a replay on one in-process Zenoh session: every chunk is
    acked, the replay holds exactly the steps taken; without a replay the outbox fills and
    stepping pauses instead of dropping."""
    session = open_session()
    agent_cfg = agent_config("tiny", "vtt", "reach")
    replay = ReplayServer(session, ReplayConfig(run="t1", capacity_steps=5000, task="reach")).start()
    overrides = {"max_episode_steps": 20}
    actor = Actor(session, ActorConfig(run="t1", actor_id="a1", task="reach", num_envs=2,
                                       chunk_steps=8, env_overrides=overrides), agent_cfg)
    try:
        out = actor.run(max_steps=60)
        assert actor.outbox.wait_empty(10), f"unacked chunks: {actor.outbox.pending()}"
        st = replay.status_fields()
        assert st["steps"] == out["env_steps"] == 60
        assert st["episodes"] == 4 and st["chunks_stored"] == actor.outbox.acked
        assert out["episodes"] == 2 and out["policy_version"] == 0
    finally:
        actor.close()
        replay.close()
    # no replay: a 2-chunk outbox fills and the loop waits (no silent drop)
    lonely = Actor(session, ActorConfig(run="t2", actor_id="a2", task="reach", num_envs=1,
                                        chunk_steps=4, outbox_capacity=2, resend_after_s=0.2,
                                        env_overrides=overrides), agent_cfg)
    stop = threading.Event()
    t = threading.Thread(target=lambda: lonely.run(stop, max_steps=1000))
    t.start()
    time.sleep(4.0)
    try:
        assert lonely.steps <= 12, "stepping must pause once the outbox is full"
        assert len(lonely.outbox) == 2 and lonely.outbox.resends >= 2
    finally:
        stop.set()
        t.join(10)
        lonely.close()
        session.close()


def test_step_chunks_on_the_wire_match_the_contract():
    session = open_session()
    got = []
    sub = session.declare_subscriber("vtt/t3/chunks/*", lambda s: got.append(s.payload.to_bytes()))
    agent_cfg = agent_config("tiny", "vtt", "reach")
    actor = Actor(session, ActorConfig(run="t3", actor_id="a3", task="reach", chunk_steps=5,
                                       env_overrides={"max_episode_steps": 8}), agent_cfg)
    try:
        actor.run(max_steps=8)
        time.sleep(0.3)
        chunks = [StepChunk.decode(b, run="t3") for b in got]
        assert [c.first_step for c in chunks] == [0, 5]
        assert chunks[0].rgb0 is not None and chunks[1].rgb0 is None
        assert chunks[1].truncated[-1] and chunks[1].chunk_seq == chunks[0].chunk_seq + 1
        assert all(c.policy_version == 0 and c.task == "reach" for c in chunks)
    finally:
        actor.close()
        sub.undeclare()
        session.close()


def test_actor_config_refuses_a_negative_seed_stream():
    with pytest.raises(ValueError, match="seed_stream"):
        ActorConfig(seed_stream=-1)


def test_weights_that_do_not_fit_are_counted_as_rejected_and_the_actor_goes_on():
    """The core reports misfit weights to the service's metrics (its observer): the actor
    counts a `bad_shape` rejection and keeps stepping with what it has."""
    import numpy as np

    from vtt.agent import SlacAgent
    from vtt.weights import to_numpy

    session = open_session()
    agent_cfg = agent_config("tiny", "vtt", "reach")
    actor = Actor(session, ActorConfig(run="t3", actor_id="a3", task="reach", chunk_steps=4,
                                       env_workers=False), agent_cfg)
    try:
        actor.start()
        weights = to_numpy(SlacAgent(agent_cfg).actor_weights())
        bad = dict(weights)
        bad[next(iter(bad))] = np.zeros((1, 1), np.float32)
        assert actor.core.offer(1, bad)
        out = actor.run(max_steps=4)
        assert out["rejected"] == {"bad_shape": 1} and out["policy_version"] == 0
        assert out["env_steps"] == 4
        from prometheus_client import generate_latest

        lines = generate_latest(actor.metrics.registry).decode().splitlines()
        bad_shape = [x for x in lines if "rejected" in x and 'reason="bad_shape"' in x
                     and not x.startswith("#")]
        assert bad_shape and bad_shape[0].endswith(" 1.0"), bad_shape
    finally:
        actor.close()
        session.close()
