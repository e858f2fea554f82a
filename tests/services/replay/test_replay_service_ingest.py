"""Replay service over real Zenoh: acks, duplicates, order, rejections, sampling, fuzz."""

from __future__ import annotations

import time
import urllib.request

import numpy as np
import pytest

from proto import ErrorReply, SampleRequest, keys
from services.metrics import MetricsServer
from services.replay.client import ReplayClient, ReplayUnavailable, SampleError
from services.replay.synthetic import ChunkMaker

RUN = "t1"  # the run of the make_replay fixture (conftest.py)


def counter(server, name, **labels) -> float:
    v = server.metrics.registry.get_sample_value(f"vtt_replay_{name}", labels or None)
    return 0.0 if v is None else v


def test_chunks_acked_once_stored_and_duplicates_dropped(make_replay, probe):
    srv = make_replay()
    chunks = ChunkMaker(RUN, "a1", chunk_steps=8, episode_steps=32).episode_chunks()
    assert probe.send_until_acked(chunks[0]).status == "stored"
    for c in chunks[1:]:
        probe.send(c)
    for c in chunks[1:]:
        ack = probe.wait_ack(c.chunk_seq)
        assert ack is not None and ack.status == "stored"
    assert srv.store.num_steps == 32 and srv.store.num_episodes == 1
    # resend two chunks: re-acked as duplicates, stored once
    probe.send(chunks[1])
    probe.send(chunks[3])
    assert probe.wait_ack(chunks[1].chunk_seq, count=2).status == "duplicate"
    assert probe.wait_ack(chunks[3].chunk_seq, count=2).status == "duplicate"
    assert srv.store.num_steps == 32
    assert counter(srv, "chunks_deduplicated_total") >= 2
    assert counter(srv, "steps_inserted_total") == 32


def test_out_of_order_chunk_not_acked_until_gap_filled(make_replay, probe):
    srv = make_replay()
    c0, c1, c2, c3 = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=16).episode_chunks()
    probe.send_until_acked(c0)
    probe.send(c2)  # skips c1: not stored, not acked
    probe.send(c3)
    assert probe.wait_ack(c2.chunk_seq, timeout=1.0) is None
    assert srv.store.num_steps == 4
    assert counter(srv, "rejected_total", reason="out_of_order") == 2
    for c in (c1, c2, c3):  # the actor resends in order
        probe.send(c)
    assert probe.wait_ack(c3.chunk_seq).status == "stored"
    assert srv.store.num_steps == 16 and srv.store.episode_finished((probe.actor_id, c0.episode_id))


def test_unknown_episode_and_invalid_chunks_rejected_with_reason(make_replay, probe):
    srv = make_replay()
    mk = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=8)
    first, second = mk.episode_chunks()
    probe.send_until_acked(first)
    orphan = mk.chunk(episode_id=99, first_step=4, k=4)  # its episode never began
    probe.send(orphan)
    ack = probe.wait_ack(orphan.chunk_seq)
    assert ack.status == "rejected" and ack.reason == "unknown_episode"
    bad = mk.chunk(episode_id=50, first_step=0, k=4)
    bad.wrench = bad.wrench.copy()
    bad.wrench[1, 2] = np.inf
    probe.send(bad)
    ack = probe.wait_ack(bad.chunk_seq)
    assert ack.status == "rejected" and ack.reason == "non_finite"
    other = ChunkMaker("otherrun", "a1").chunk(0, 0, 2)
    probe.send(other)  # published on our key, but of another run
    probe.send(second)
    assert probe.wait_ack(second.chunk_seq).status == "stored"
    assert counter(srv, "rejected_total", reason="wrong_run") == 1
    assert counter(srv, "rejected_total", reason="unknown_episode") == 1
    assert srv.store.num_steps == 8


def test_sampling_kinds_and_errors(make_replay, probe, sessions):
    srv = make_replay(min_size=1)
    client = ReplayClient(sessions[1], RUN, slack_s=5.0)
    # the replay's queryable reaches the client's session asynchronously: a query sent before
    # it has arrived finds no replay (a loaded machine took longer than a first query)
    deadline = time.monotonic() + 30.0
    while True:
        try:
            client.sample("model", 4, timeout=0.2)
        except SampleError as e:
            assert e.reason in ("insufficient_data", "rate_limited")
            break
        except ReplayUnavailable:
            assert time.monotonic() < deadline, "the replay never answered"
            time.sleep(0.2)
            continue
        pytest.fail("an empty replay served a batch")
    mk = ChunkMaker(RUN, "a1", chunk_steps=8, episode_steps=24)
    for _ in range(3):
        for c in mk.episode_chunks():
            probe.send_until_acked(c)
    for kind in ("model", "sac", "misaligned"):
        b = client.sample(kind, 5, timeout=2.0)
        assert b["rgb"].shape == (5, 9, 3, 84, 84) and b["rgb"].dtype == np.uint8
        assert b["wrench"].shape == (5, 9, 6) and b["contact"].shape == (5, 9)
        assert (
            b["action"].shape == (5, 8, 3)
            and b["reward"].shape == (5, 8)
            and b["done"].shape == (5, 8)
        )
    assert counter(srv, "samples_served_total", kind="misaligned") == 1
    # a bad request gets an error reply with its reason
    replies = list(sessions[1].get(keys.sample(RUN), payload=b"\x93junk", timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert counter(srv, "rejected_total", reason="malformed") == 1
    # a batch over the limit is refused by the replay's decoder, with its reason
    big = SampleRequest(RUN, "sac", 10**6, 1.0).encode()
    (reply,) = list(sessions[1].get(keys.sample(RUN), payload=big, timeout=5.0))
    assert ErrorReply.decode(reply.err.payload.to_bytes()).reason == "bad_value"


def test_rate_limiter_times_out_with_reason(make_replay, probe, sessions):
    make_replay(min_size=10_000)
    client = ReplayClient(sessions[1], RUN, slack_s=5.0)
    for c in ChunkMaker(RUN, "a1", chunk_steps=8, episode_steps=16).episode_chunks():
        probe.send_until_acked(c)
    t = time.monotonic()
    with pytest.raises(SampleError) as e:
        client.sample("model", 2, timeout=0.3)
    assert e.value.reason == "rate_limited" and 0.25 < time.monotonic() - t < 5.0


def test_fuzzed_input_does_not_break_the_live_service(make_replay, probe, sessions):
    srv = make_replay()
    client = ReplayClient(sessions[1], RUN, slack_s=5.0)
    mk = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=12)
    good = mk.episode_chunks()
    probe.send_until_acked(good[0])
    rng = np.random.default_rng(1)
    seed = good[1].encode()
    for i in range(150):
        b = bytearray(seed)
        if i % 3 == 0:
            b = bytearray(
                rng.integers(0, 256, size=rng.integers(0, 2000), dtype=np.uint8).tobytes()
            )
        elif i % 3 == 1:
            b = b[: rng.integers(0, len(b))]
        else:
            for j in rng.integers(0, 200, size=4):  # corrupt the header fields
                b[j] = rng.integers(0, 256)
        probe.send(bytes(b))
        if i % 10 == 0:
            list(sessions[1].get(keys.sample(RUN), payload=bytes(b[:300]), timeout=2.0))
    for c in good[1:]:
        probe.send(c)
    assert probe.wait_ack(good[-1].chunk_seq).status in ("stored", "duplicate")
    assert srv.store.num_steps == 12
    assert client.sample("model", 3, timeout=2.0)["rgb"].shape[0] == 3
    assert (
        sum(
            srv.metrics.registry.get_sample_value("vtt_replay_rejected_total", {"reason": r}) or 0
            for r in (
                "malformed",
                "bad_shape",
                "bad_value",
                "unknown_schema",
                "bad_field_type",
                "missing_field",
                "bad_id",
                "wrong_message",
                "extra_field",
                "bad_dtype",
                "non_finite",
                "key_mismatch",
                "wrong_run",
                "out_of_order",
                "over_limit",
                "unknown_episode",
                "overlap",
            )
        )
        >= 100
    )


def test_liveliness_counts_actors_and_metrics_endpoint(make_replay, probe, sessions):
    srv = make_replay()
    tok = sessions[1].liveliness().declare_token(keys.alive(RUN, "actor", "a1"))
    deadline = time.monotonic() + 5
    while srv.actors_alive != 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert srv.actors_alive == 1
    probe.send_until_acked(
        ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=4).episode_chunks()[0]
    )
    http = MetricsServer(0, [srv.metrics.registry])
    try:
        text = urllib.request.urlopen(http.url, timeout=5).read().decode()
    finally:
        http.close()
    for name in (
        "vtt_replay_steps_inserted_total 4.0",
        "vtt_replay_chunks_inserted_total 1.0",
        "vtt_replay_chunks_deduplicated_total",
        "vtt_replay_size_steps 4.0",
        "vtt_replay_size_episodes 1.0",
        "vtt_replay_memory_bytes",
        "vtt_replay_disk_bytes",
        "vtt_replay_samples_served_total",
        "vtt_replay_ingest_latency_seconds_bucket",
        "vtt_replay_actors_alive_actors 1.0",
    ):
        assert name in text, name
    tok.undeclare()
    deadline = time.monotonic() + 5
    while srv.actors_alive != 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert srv.actors_alive == 0
