"""Property-based fuzzing of a live replay's ingest (hypothesis, real Zenoh over loopback):
hostile messages (any bytes, mutated encodings, valid structure with hostile fields,
oversized payloads, well-formed chunks it cannot store) interleaved with the valid chunks of
an episode. Every valid chunk is stored exactly once and acked `stored` once; every bad
message is counted once under vtt_replay_rejected_total{reason}, with the reason the
replay's own decoder gives for it."""

from __future__ import annotations

import itertools
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from replay_probe import RUN

from proto import Limits, ProtocolError, keys
from services.replay.synthetic import ChunkMaker

LIMITS = Limits(image_shape=(3, 4, 4), max_chunk_bytes=8192)
IMG = LIMITS.image_shape
_seqs = itertools.count(1 << 40, 1000)  # valid chunks' seqs; hostile ones live at 1 << 50
_hostile_seqs = itertools.count(1 << 50)
_episodes = itertools.count(1)


@pytest.fixture
def live(make_replay, probe):
    srv = make_replay(limits=LIMITS, capacity_steps=100_000)
    warm = ChunkMaker(RUN, probe.actor_id, chunk_steps=1, episode_steps=1, image_shape=IMG)
    warm.seq = next(_seqs)
    probe.send_until_acked(warm.episode_chunks(episode_id=0)[0])  # routes are up
    return srv, probe


def rejected(srv) -> Counter:
    out = Counter()
    for metric in srv.metrics.registry.collect():
        for s in metric.samples:
            if s.name == "vtt_replay_rejected_total":
                out[s.labels["reason"]] += int(s.value)
    return out


def template() -> dict:
    mk = ChunkMaker(RUN, "a1", chunk_steps=3, image_shape=IMG, seed=1)
    mk.seq = next(_hostile_seqs)
    return msgpack.unpackb(mk.chunk(next(_episodes) + 10**6, 0, 3).encode(), raw=False)


hostile_values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=70),
    st.binary(max_size=40), st.lists(st.integers(-2, 2**31), max_size=5),
    st.fixed_dictionaries({"dtype": st.sampled_from(["float32", "uint8", "bool", "x"]),
                           "shape": st.lists(st.sampled_from([0, 1, 3, 4, 2**31 - 1]),
                                             max_size=5),
                           "data": st.binary(max_size=64)}),
)


@st.composite
def hostile_message(draw) -> bytes:
    kind = draw(st.sampled_from(["bytes", "mutated", "fields", "array", "oversized",
                                 "orphan", "other_dim"]))
    if kind == "bytes":
        return draw(st.binary(max_size=600))
    if kind == "oversized":
        return bytes(LIMITS.max_chunk_bytes + 1 + draw(st.integers(0, 100)))
    if kind in ("orphan", "other_dim"):  # well formed; the store cannot take it
        mk = ChunkMaker(RUN, "a1", action_dim=3 if kind == "orphan" else 5, chunk_steps=2,
                        image_shape=IMG)
        mk.seq = next(_hostile_seqs)
        first = 4 if kind == "orphan" else 0
        return mk.chunk(next(_episodes) + 10**6, first, 2).encode()
    obj = template()
    if kind == "mutated":
        b = bytearray(msgpack.packb(obj, use_bin_type=True))
        for _ in range(draw(st.integers(1, 3))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] = draw(st.integers(0, 255))
        return bytes(b)
    if kind == "array":  # an array map with a hostile dtype, shape or data
        name = draw(st.sampled_from(["rgb", "wrench", "contact", "action", "reward",
                                     "terminated", "truncated", "rgb0", "wrench0"]))
        obj[name] = {
            "dtype": draw(st.sampled_from(["float32", "uint8", "bool", "float64", "int64"])),
            "shape": draw(st.one_of(
                st.lists(st.sampled_from([0, 1, 3, 4, 84, 2**31 - 1]), max_size=5),
                st.permutations([0, 2**31 - 1, 2**31 - 1, 3]))),
            "data": draw(st.one_of(st.just(b""), st.binary(max_size=48),
                                   st.just(b"\x02" * 3), st.just(b"\x7f\xc0\x00\x00"))),
        }
        return msgpack.packb(obj, use_bin_type=True)
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(sorted(obj)))
        if draw(st.booleans()):
            obj[name] = draw(hostile_values)
        else:
            obj.pop(name)
    return msgpack.packb(obj, use_bin_type=True)


def expected_reason(srv, key: str, payload: bytes) -> str | None:
    """The reason the replay must count for `payload` (None: it is a valid chunk)."""
    if len(payload) > LIMITS.max_chunk_bytes:
        return "oversized"
    try:
        chunk = srv._decode_chunk(key, payload)
    except ProtocolError as e:
        return e.reason
    if chunk.action.shape[1] != srv.store.action_dim:
        return "store_error"
    if chunk.first_step > 0 and srv.store.episode_length((chunk.actor_id, chunk.episode_id)) \
            is None:
        return "unknown_episode"
    return None


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(bad=st.lists(hostile_message(), min_size=1, max_size=6),
       steps=st.integers(1, 10), k=st.integers(1, 4), data=st.data())
def test_live_ingest_stores_valid_chunks_once_and_counts_every_bad_one(live, bad, steps, k,
                                                                       data):
    srv, probe = live
    key = keys.chunks(RUN, probe.actor_id)
    bad = [(b, expected_reason(srv, key, b)) for b in bad]
    bad = [(b, r) for b, r in bad if r is not None]  # a mutation may leave a valid chunk
    mk = ChunkMaker(RUN, probe.actor_id, chunk_steps=k, episode_steps=steps, image_shape=IMG,
                    seed=steps)
    mk.seq = next(_seqs)
    good = mk.episode_chunks(episode_id=next(_episodes))
    slots = sorted(data.draw(st.lists(st.integers(0, len(good)), min_size=len(bad),
                                      max_size=len(bad))))
    before, steps0, stored0 = rejected(srv), srv.store.steps_inserted, srv.counts["stored"]
    sent_bad = iter(bad)
    for i, c in enumerate([*good, None]):
        while slots and slots[0] == i:
            slots.pop(0)
            probe.send(next(sent_bad)[0])
        if c is not None:
            probe.send(c)
    for c in good:
        ack = probe.wait_ack(c.chunk_seq, timeout=10.0)
        assert ack is not None and ack.status == "stored", (c.chunk_seq, ack)
    want = Counter(r for _, r in bad)
    deadline = time.monotonic() + 10
    while rejected(srv) - before != want and time.monotonic() < deadline:
        time.sleep(0.02)
    assert rejected(srv) - before == want
    assert srv.store.steps_inserted - steps0 == steps
    assert srv.counts["stored"] - stored0 == len(good)
    assert all(len(probe.acks_for(c.chunk_seq)) == 1 for c in good)
    np.testing.assert_array_equal(  # and stored as sent
        srv.store._action[srv.store._by_key[(probe.actor_id, good[-1].episode_id)]
                          .slots[steps]], good[-1].action[-1])
