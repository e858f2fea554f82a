"""proto: hostile but well-formed messages (empty arrays with huge dims, bool bytes other than
0/1) are refused with ProtocolError and a reason, never a numpy ValueError."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from test_proto_codec import SMALL, make_batch, make_chunk

from proto import Batch, ProtocolError, StepChunk, Weights

HUGE_EMPTY = [0, 2**31 - 1, 2**31 - 1, 2**31 - 1]


def _wire(msg) -> dict:
    return msgpack.unpackb(msg.encode(), raw=False)


def _pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize("field", ["action", "rgb", "reward", "contact"])
def test_chunk_array_with_zero_and_huge_dims_is_a_protocol_error(field):
    obj = _wire(make_chunk())
    obj[field] = {"dtype": obj[field]["dtype"], "shape": HUGE_EMPTY, "data": b""}
    with pytest.raises(ProtocolError) as e:
        StepChunk.decode(_pack(obj), SMALL)
    assert e.value.reason == "bad_shape"


def test_batch_array_with_zero_and_huge_dims_is_a_protocol_error():
    obj = _wire(make_batch())
    obj["wrench"] = {"dtype": "float32", "shape": [0, 2**31 - 1, 2**31 - 1], "data": b""}
    with pytest.raises(ProtocolError) as e:
        Batch.decode(_pack(obj), SMALL)
    assert e.value.reason == "bad_shape"


def test_weights_tensor_with_zero_and_huge_dims_is_a_protocol_error():
    w = Weights.from_arrays("r1", 1, 0, {"a": np.zeros(0, np.float32)})
    obj = _wire(w)
    obj["shapes"] = [HUGE_EMPTY]
    from proto import weights_digest

    obj["digest"] = weights_digest(obj["names"], obj["dtypes"], obj["shapes"], obj["tensors"])
    with pytest.raises(ProtocolError) as e:
        Weights.decode(_pack(obj), SMALL)
    assert e.value.reason == "bad_shape"


def test_bool_arrays_hold_only_zero_or_one():
    obj = _wire(make_chunk(k=3))
    obj["contact"]["data"] = b"\x00\x02\x00"
    with pytest.raises(ProtocolError) as e:
        StepChunk.decode(_pack(obj), SMALL)
    assert e.value.reason == "bad_value"
