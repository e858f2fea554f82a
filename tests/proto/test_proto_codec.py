"""proto codec: round trips of every message, every rejection reason, fuzzed bytes."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from proto import (
    MESSAGES,
    REASONS,
    Ack,
    Batch,
    ErrorReply,
    Heartbeat,
    Limits,
    ProtocolError,
    SampleRequest,
    Status,
    StepChunk,
    Weights,
    WeightsAnnounce,
)
from proto.codec import array_to_wire

SMALL = Limits(image_shape=(3, 4, 4))  # tiny frames keep hypothesis fast; logic is the same
ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)


def make_chunk(k=3, a=3, first_step=0, seq=0, limits=SMALL, **kw) -> StepChunk:
    rng = np.random.default_rng(seq)
    img = limits.image_shape
    c = StepChunk(
        run="r1",
        actor_id="a1",
        episode_id=5,
        chunk_seq=seq,
        first_step=first_step,
        policy_version=2,
        task="pushing",
        rgb=rng.integers(0, 256, (k, *img), dtype=np.uint8),
        wrench=rng.standard_normal((k, 6)).astype(np.float32),
        contact=rng.random(k) < 0.5,
        action=rng.uniform(-1, 1, (k, a)).astype(np.float32),
        reward=rng.standard_normal(k).astype(np.float32),
        terminated=np.zeros(k, bool),
        truncated=np.zeros(k, bool),
    )
    if first_step == 0:
        c.rgb0 = rng.integers(0, 256, img, dtype=np.uint8)
        c.wrench0 = np.zeros(6, np.float32)
        c.contact0 = False
    for key, v in kw.items():
        setattr(c, key, v)
    return c


def make_batch(b=2, s=3, a=3, limits=SMALL) -> Batch:
    rng = np.random.default_rng(0)
    return Batch(
        run="r1",
        kind="model",
        request_id=7,
        rgb=rng.integers(0, 256, (b, s + 1, *limits.image_shape), dtype=np.uint8),
        wrench=rng.standard_normal((b, s + 1, 6)).astype(np.float32),
        contact=np.zeros((b, s + 1), np.float32),
        action=np.zeros((b, s, a), np.float32),
        reward=np.zeros((b, s), np.float32),
        done=np.zeros((b, s), np.float32),
    )


def assert_equal_msgs(a, b):
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
        else:
            assert x == y, name


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    k=st.integers(1, 8),
    a=st.integers(1, 16),
    first=st.integers(0, 1000),
    seq=st.integers(0, 2**63 - 1),
    run=ids,
    actor=ids,
    end=st.booleans(),
)
def test_step_chunk_round_trip(k, a, first, seq, run, actor, end):
    c = make_chunk(k, a, first, seq % 1000)
    c.run, c.actor_id, c.chunk_seq = run, actor, seq
    c.truncated[-1] = end
    back = StepChunk.decode(c.encode(), SMALL, run=run)
    assert_equal_msgs(c, back)
    assert not back.rgb.flags.writeable  # zero-copy views are read-only
    assert back.ends_episode == end


def test_paper_size_chunk_round_trip():
    c = make_chunk(16, 3, limits=Limits())
    data = c.encode()
    assert len(data) < 16 * (3 * 84 * 84 + 200) + 3 * 84 * 84 + 1000
    assert_equal_msgs(c, StepChunk.decode(data))


@settings(max_examples=30, deadline=None)
@given(b=st.integers(1, 6), s=st.integers(1, 9), a=st.integers(1, 16))
def test_batch_round_trip(b, s, a):
    m = make_batch(b, s, a)
    back = Batch.decode(m.encode(), SMALL, run="r1")
    assert_equal_msgs(m, back)
    assert set(back.arrays()) == {"rgb", "wrench", "contact", "action", "reward", "done"}


@settings(max_examples=40, deadline=None)
@given(
    msg=st.one_of(
        st.builds(
            Ack,
            run=ids,
            actor_id=ids,
            chunk_seq=st.integers(0, 2**63 - 1),
            status=st.sampled_from(["stored", "duplicate"]),
            reason=st.just(""),
            replay_id=ids,
        ),
        st.builds(
            Ack,
            run=ids,
            actor_id=ids,
            chunk_seq=st.integers(0, 100),
            status=st.just("rejected"),
            reason=st.sampled_from(REASONS),
            replay_id=ids,
        ),
        st.builds(
            SampleRequest,
            run=ids,
            kind=st.sampled_from(["model", "sac", "misaligned"]),
            batch_size=st.integers(1, 1024),
            timeout=st.floats(0, 600),
            request_id=st.integers(0, 2**62),
        ),
        st.builds(
            ErrorReply, run=ids, reason=st.sampled_from(REASONS), detail=st.text(max_size=100)
        ),
        st.builds(
            WeightsAnnounce,
            run=ids,
            version=st.integers(0, 2**40),
            learner_step=st.integers(0, 2**40),
            digest=st.from_regex(r"[0-9a-f]{64}", fullmatch=True),
        ),
        st.builds(
            Heartbeat,
            run=ids,
            role=st.sampled_from(["actor", "replay", "learner"]),
            id=ids,
            seq=st.integers(0, 2**40),
            time=st.floats(0, 2e9),
        ),
        st.builds(
            Status,
            run=ids,
            role=st.just("replay"),
            id=ids,
            time=st.floats(0, 2e9),
            fields=st.dictionaries(
                st.from_regex(r"[a-z_]{1,20}", fullmatch=True),
                st.one_of(
                    st.integers(-(2**40), 2**40),
                    st.booleans(),
                    st.text(max_size=20),
                    st.floats(allow_nan=False, allow_infinity=False),
                ),
                max_size=10,
            ),
        ),
    )
)
def test_small_messages_round_trip(msg):
    back = type(msg).decode(msg.encode(), SMALL)
    assert_equal_msgs(msg, back)


def test_weights_round_trip_and_digest():
    arrays = {
        "encoder.w": np.arange(12, dtype=np.float32).reshape(3, 4),
        "head.b": np.ones(5, np.float16),
        "steps": np.array([3], np.int64),
    }
    w = Weights.from_arrays("r1", 4, 1000, arrays)
    back = Weights.decode(w.encode(), run="r1")
    assert back.digest == w.digest and back.announce() == w.announce()
    for k, v in back.arrays().items():
        assert np.array_equal(v, arrays[k]) and v.dtype == arrays[k].dtype
    obj = msgpack.unpackb(w.encode())
    t = bytearray(obj["tensors"][0])
    t[0] ^= 1
    obj["tensors"][0] = bytes(t)
    with pytest.raises(ProtocolError) as e:
        Weights.decode(msgpack.packb(obj))
    assert e.value.reason == "bad_digest"


# ---------------------------------------------------------------- rejections, one per reason
def wire(msg) -> dict:
    return msg.to_wire()


def reject(obj_or_bytes, cls=StepChunk, limits=SMALL, run=None) -> str:
    data = (
        obj_or_bytes
        if isinstance(obj_or_bytes, bytes)
        else msgpack.packb(obj_or_bytes, use_bin_type=True)
    )
    with pytest.raises(ProtocolError) as e:
        cls.decode(data, limits, run=run)
    assert e.value.reason in REASONS
    return e.value.reason


def with_(obj: dict, **changes) -> dict:
    out = dict(obj)
    for k, v in changes.items():
        if v is ...:
            out.pop(k, None)
        else:
            out[k] = v
    return out


def test_every_decoder_reason():
    c = wire(make_chunk())
    nan = make_chunk().wrench.copy()
    nan[0, 0] = np.nan
    cases = {
        "oversized": (make_chunk().encode(), Limits(image_shape=(3, 4, 4), max_chunk_bytes=100)),
        "malformed": (b"\xc1garbage",),
        "unknown_schema": (with_(c, schema=2),),
        "wrong_message": (with_(c, type="ack"),),
        "missing_field": (with_(c, task=...),),
        "extra_field": (with_(c, bonus=1),),
        "bad_field_type": (with_(c, episode_id="5"),),
        "bad_value": (with_(c, chunk_seq=-1),),
        "bad_id": (with_(c, actor_id="a/b"),),
        "bad_dtype": (with_(c, wrench=array_to_wire(np.zeros((3, 6), np.float64))),),
        "bad_shape": (with_(c, wrench=array_to_wire(np.zeros((2, 6), np.float32))),),
        "non_finite": (with_(c, wrench=array_to_wire(nan)),),
        "over_limit": (with_(c, action=array_to_wire(np.zeros((3, 17), np.float32))),),
    }
    for reason, (data, *lim) in cases.items():
        assert reject(data, limits=lim[0] if lim else SMALL) == reason, reason
    assert reject(c, run="other") == "wrong_run"
    assert reject(msgpack.packb([1, 2])) == "malformed"
    assert reject(msgpack.packb({"a": 1}) + b"\x00") == "malformed"  # trailing bytes


def test_chunk_semantic_rejections():
    c = wire(make_chunk())
    assert reject(with_(c, rgb0=...)) == "missing_field"  # first chunk without reset obs
    assert reject(wire(make_chunk(first_step=4, rgb0=np.zeros((3, 4, 4), np.uint8)))) == "bad_value"
    t = make_chunk()
    t.terminated[0] = True  # an episode must end on a chunk's last step
    assert reject(wire(t)) == "bad_value"
    assert reject(with_(c, rgb=array_to_wire(np.zeros((3, 3, 4, 5), np.uint8)))) == "bad_shape"
    assert (
        reject(with_(c, rgb={"dtype": "uint8", "shape": [3, 3, 4, 4], "data": b"\x00" * 7}))
        == "bad_shape"
    )
    assert reject(with_(c, rgb={"dtype": "object", "shape": [1], "data": b"\x00"})) == "bad_dtype"
    assert reject(with_(c, rgb={"dtype": "uint8", "shape": [1]})) == "missing_field"
    assert reject(with_(c, episode_id=True)) == "bad_field_type"  # bool is not an int
    assert reject(with_(c, actor_id="x" * 65)) == "bad_id"
    long_k = Limits(image_shape=(3, 4, 4), max_chunk_steps=2)
    assert reject(c, limits=long_k) == "over_limit"


def test_other_message_rejections():
    req = wire(SampleRequest("r1", "sac", 256, 1.0))
    assert reject(with_(req, kind="other"), SampleRequest) == "bad_value"
    assert reject(with_(req, batch_size=5000), SampleRequest) == "bad_value"
    assert reject(with_(req, timeout=float("nan")), SampleRequest) == "non_finite"
    b = wire(make_batch())
    assert (
        reject(with_(b, action=array_to_wire(np.zeros((2, 4, 3), np.float32))), Batch)
        == "bad_shape"
    )  # S+1 frames
    ack = wire(Ack("r1", "a1", 3, "rejected", "", "replay"))
    assert reject(ack, Ack) == "bad_value"  # rejected needs a reason
    st_ = wire(Status("r1", "replay", "replay", 1.0, {"x": 1}))
    assert reject(with_(st_, fields={"x": [1]}), Status) == "bad_field_type"
    assert reject(with_(st_, role="king"), Status) == "bad_value"


# ---------------------------------------------------------------- fuzz: only ProtocolError
def _mutations(data: bytes, rng: np.random.Generator, n: int):
    for _ in range(n):
        b = bytearray(data)
        op = rng.integers(4)
        if op == 0:  # flip bytes
            for i in rng.integers(0, len(b), size=rng.integers(1, 8)):
                b[i] = rng.integers(0, 256)
        elif op == 1:  # truncate
            b = b[: rng.integers(0, len(b))]
        elif op == 2:  # insert junk
            i = rng.integers(0, len(b))
            b[i:i] = rng.integers(0, 256, size=rng.integers(1, 16), dtype=np.uint8).tobytes()
        else:  # random bytes
            b = bytearray(rng.integers(0, 256, size=rng.integers(0, 300), dtype=np.uint8).tobytes())
        yield bytes(b)


def test_fuzzed_bytes_raise_only_protocol_error():
    rng = np.random.default_rng(0)
    seeds = [
        make_chunk().encode(),
        make_chunk(first_step=3).encode(),
        make_batch().encode(),
        SampleRequest("r1", "model", 32).encode(),
        Ack("r1", "a", 1, "stored").encode(),
    ]
    n = 0
    for data in seeds:
        for bad in _mutations(data, rng, 300):
            for cls in MESSAGES.values():
                try:
                    cls.decode(bad, SMALL)
                except ProtocolError as e:
                    assert e.reason in REASONS
                n += 1
    assert n > 10000


@settings(max_examples=200, deadline=None)
@given(
    obj=st.recursive(
        st.none()
        | st.booleans()
        | st.integers(-(2**63), 2**64 - 1)
        | st.floats()
        | st.text(max_size=20)
        | st.binary(max_size=40),
        lambda children: (
            st.lists(children, max_size=4)
            | st.dictionaries(st.text(max_size=10), children, max_size=5)
        ),
        max_leaves=30,
    )
)
def test_fuzzed_msgpack_structures(obj):
    data = msgpack.packb(obj, use_bin_type=True)
    for cls in MESSAGES.values():
        with pytest.raises(ProtocolError):
            cls.decode(data, SMALL)
