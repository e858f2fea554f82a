"""Property-based fuzzing of the wire codec (hypothesis, shrinking failures to a minimal
example): any bytes, mutated encodings and structurally valid messages with hostile fields
either decode to a valid message (one that re-encodes to an equal message) or raise
ProtocolError with a known reason. Nothing else escapes a decoder."""

from __future__ import annotations

import math

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_proto_codec import SMALL, assert_equal_msgs, make_batch, make_chunk

from proto import (
    MESSAGES,
    REASONS,
    Ack,
    ProtocolError,
    SampleRequest,
    Status,
    Weights,
    WeightsAnnounce,
)
from proto.codec import DTYPES

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

SEEDS = {
    "step_chunk": make_chunk().encode(),
    "step_chunk_later": make_chunk(first_step=3, k=2, a=5).encode(),
    "batch": make_batch().encode(),
    "ack": Ack("r1", "a1", 3, "held", "", "replay", retry_after=2.0).encode(),
    "sample_request": SampleRequest("r1", "misaligned", 32, 1.5, 9).encode(),
    "weights": Weights.from_arrays("r1", 2, 10, {"w": np.ones((2, 3), np.float32),
                                                 "b": np.zeros(0, np.int64)}).encode(),
    "announce": WeightsAnnounce("r1", 2, 10, "0" * 64).encode(),
    "status": Status("r1", "replay", "replay", 1.0, {"x": 1, "y": "z"}).encode(),
}


def decode_all(data: bytes) -> None:
    """Every decoder: a valid message that round-trips, or ProtocolError with a reason."""
    for cls in MESSAGES.values():
        try:
            msg = cls.decode(data, SMALL)
        except ProtocolError as e:
            assert e.reason in REASONS
            continue
        again = cls.decode(msg.encode(), SMALL)
        assert_equal_msgs(msg, again)
        for v in vars(msg).values():
            if isinstance(v, np.ndarray):
                assert not v.flags.writeable
                if v.dtype.kind == "f":
                    assert np.isfinite(v).all()


@FUZZ
@given(data=st.binary(max_size=3000))
def test_any_bytes(data):
    decode_all(data)


@FUZZ
@given(seed=st.sampled_from(sorted(SEEDS)), data=st.data())
def test_mutated_encodings(seed, data):
    b = bytearray(SEEDS[seed])
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "delete"]))
        if not b:
            break
        i = data.draw(st.integers(0, len(b) - 1))
        if op == "flip":
            b[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        else:
            del b[i : i + data.draw(st.integers(1, 8))]
    decode_all(bytes(b))


# ---------------------------------------------------------------- structurally valid, hostile
hostile_ints = st.one_of(
    st.integers(-(2**63), 2**64 - 1),
    st.sampled_from([0, -1, 1, 2**31 - 1, 2**31, 2**32, 2**63 - 1, 2**63, 2**64 - 1]),
)
hostile_dims = st.lists(st.one_of(st.sampled_from([0, 1, 2, 3, 4, 6, 9, 2**31 - 1, 2**31]),
                                  st.integers(-3, 70)), max_size=9)


@st.composite
def hostile_arrays(draw):
    dtype = draw(st.one_of(st.sampled_from(DTYPES), st.text(max_size=8)))
    shape = draw(st.one_of(hostile_dims, st.just("3"), st.none()))
    if draw(st.booleans()) and isinstance(shape, list) and dtype in DTYPES:
        # data of exactly the claimed size, when that is small: passes the length check
        try:
            n = math.prod(shape) * np.dtype(dtype).itemsize
        except (TypeError, ValueError, OverflowError):
            n = 0
        data = draw(st.binary(min_size=min(max(n, 0), 4096), max_size=min(max(n, 0), 4096)))
    else:
        data = draw(st.binary(max_size=64))
    arr = {"dtype": dtype, "shape": shape, "data": data}
    if draw(st.integers(0, 9)) == 0:
        arr[draw(st.sampled_from(["dtype", "shape", "data", "extra"]))] = draw(hostile_values)
    return arr


hostile_values = st.one_of(
    st.none(), st.booleans(), hostile_ints,
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=70), st.binary(max_size=40),
    st.lists(st.integers(-2, 2**31), max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(-(2**63), 2**64 - 1), max_size=3),
)


@FUZZ
@given(seed=st.sampled_from(sorted(SEEDS)), data=st.data())
def test_valid_structure_with_hostile_fields(seed, data):
    obj = msgpack.unpackb(SEEDS[seed], raw=False)
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["set", "array", "delete", "add"]))
        name = data.draw(st.sampled_from(sorted(obj))) if obj else "schema"
        if op == "set":
            obj[name] = data.draw(hostile_values)
        elif op == "array":
            obj[name] = data.draw(hostile_arrays())
        elif op == "delete":
            obj.pop(name, None)
        else:
            obj[data.draw(st.text(max_size=10))] = data.draw(hostile_values)
    decode_all(msgpack.packb(obj, use_bin_type=True))
