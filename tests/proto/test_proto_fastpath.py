"""In-place message layout (PackedLayout, Batch.layout): the same bytes as the encoder."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proto import DEMO_WINDOWS, Batch
from proto.codec import ArraySlot, PackedLayout, pack
from proto.errors import ProtocolError


def _batch_arrays(rng, b, s, a):
    return {
        "rgb": rng.integers(0, 256, (b, s + 1, 3, 84, 84), dtype=np.uint8),
        "wrench": rng.standard_normal((b, s + 1, 6)).astype(np.float32),
        "contact": (rng.random((b, s + 1)) < 0.5).astype(np.float32),
        "action": rng.uniform(-1, 1, (b, s, a)).astype(np.float32),
        "reward": rng.standard_normal((b, s)).astype(np.float32),
        "done": (rng.random((b, s)) < 0.1).astype(np.float32),
    }


@settings(max_examples=25, deadline=None)
@given(
    b=st.integers(1, 6),
    s=st.integers(1, 9),
    a=st.integers(1, 16),
    kind=st.sampled_from(["model", "sac", "misaligned"]),
    request_id=st.one_of(st.integers(0, 300), st.integers(0, (1 << 63) - 1)),
    run=st.text("abcXYZ019_-", min_size=1, max_size=64),
)
def test_batch_layout_bytes_equal_encode(b, s, a, kind, request_id, run):
    arrays = _batch_arrays(np.random.default_rng(b * 100 + s), b, s, a)
    n_demo = (b * 7 + s) % (b + 1)  # 0..b
    layout = Batch.layout(run, kind, request_id,
                          {k: (v.shape, v.dtype) for k, v in arrays.items()}, n_demo)
    buf = bytearray(layout.nbytes)
    views = layout.fill(buf)
    for k, v in views.items():
        assert v.flags.writeable and v.flags.c_contiguous
        v[...] = arrays[k]
    ref = Batch.from_arrays(run, kind, arrays | {DEMO_WINDOWS: n_demo}, request_id).encode()
    assert bytes(buf) == ref
    back = Batch.decode(bytes(buf), run=run)
    assert back.kind == kind and back.request_id == request_id
    assert back.demo_windows == n_demo
    assert back.arrays().get(DEMO_WINDOWS, 0) == n_demo
    for k in arrays:
        np.testing.assert_array_equal(back.arrays()[k], arrays[k])


def test_filled_buffer_reused_for_another_batch():
    """A buffer filled twice holds the second batch only (what the replay's pool does)."""
    rng = np.random.default_rng(3)
    first, second = _batch_arrays(rng, 4, 8, 3), _batch_arrays(rng, 4, 8, 3)
    shapes = {k: (v.shape, v.dtype) for k, v in first.items()}
    buf = None
    for arrays, rid in ((first, 1), (second, 2)):
        layout = Batch.layout("r1", "sac", rid, shapes)
        buf = buf if buf is not None and len(buf) == layout.nbytes else bytearray(layout.nbytes)
        for k, v in layout.fill(buf).items():
            v[...] = arrays[k]
    assert bytes(buf) == Batch.from_arrays("r1", "sac", second, 2).encode()


@pytest.mark.parametrize("n", [0, 1, 255, 256, 65535, 65536, 70001])
def test_bin_headers_match_msgpack(n):
    layout = PackedLayout({"x": ArraySlot("uint8", (n,)), "tail": 7})
    buf = bytearray(layout.nbytes)
    views = layout.fill(buf)
    views["x"][...] = np.arange(n) % 251
    ref = pack(
        {
            "x": {
                "dtype": "uint8",
                "shape": [n],
                "data": (np.arange(n) % 251).astype(np.uint8).tobytes(),
            },
            "tail": 7,
        }
    )
    assert bytes(buf) == ref


def test_large_maps_and_plain_values():
    msg = {f"k{i}": i * 1000 for i in range(20)}  # map16 header
    msg["arr"] = ArraySlot(np.float64, (2, 3))
    msg["s"] = "text"
    layout = PackedLayout(msg)
    buf = bytearray(layout.nbytes)
    layout.fill(buf)["arr"][...] = [[1, 2, 3], [4, 5, 6]]
    obj = msgpack.unpackb(bytes(buf), raw=False)
    assert len(obj) == 22 and obj["k19"] == 19000 and obj["s"] == "text"
    got = np.frombuffer(obj["arr"]["data"], "<f8").reshape(obj["arr"]["shape"])
    np.testing.assert_array_equal(got, [[1, 2, 3], [4, 5, 6]])


def test_layout_rejects_bad_input():
    arrays = _batch_arrays(np.random.default_rng(0), 2, 3, 2)
    shapes = {k: (v.shape, v.dtype) for k, v in arrays.items()}
    with pytest.raises(ValueError, match="kind"):
        Batch.layout("r1", "bogus", 0, shapes)
    with pytest.raises(ValueError, match="shapes must name"):
        Batch.layout("r1", "sac", 0, {k: shapes[k] for k in list(shapes)[:-1]})
    with pytest.raises(ValueError, match="rgb must be uint8"):
        Batch.layout("r1", "sac", 0, {**shapes, "rgb": (shapes["rgb"][0], np.float32)})
    with pytest.raises(ValueError, match="cannot travel"):
        ArraySlot("complex64", (2,))
    with pytest.raises(ValueError, match="shape"):
        ArraySlot("uint8", (2, -1))
    with pytest.raises(ValueError, match="shape"):
        ArraySlot("uint8", (True,))
    with pytest.raises(ValueError, match="demo_windows=3 outside"):
        Batch.layout("r1", "sac", 0, shapes, demo_windows=3)
    layout = Batch.layout("r1", "sac", 0, shapes)
    with pytest.raises(ValueError, match="exactly"):
        layout.fill(bytearray(layout.nbytes + 1))
    with pytest.raises(ValueError, match="exactly"):
        layout.fill(bytes(layout.nbytes))


def test_demo_windows_absent_is_none_and_over_the_batch_is_refused():
    """A sender that predates the field says no window is a demonstration; a count over B
    or below 0 is a protocol error, not a batch."""
    arrays = _batch_arrays(np.random.default_rng(1), 2, 3, 2)
    wire = Batch.from_arrays("r1", "sac", arrays).to_wire()
    del wire["demo_windows"]
    assert Batch.decode(pack(wire)).demo_windows == 0
    assert DEMO_WINDOWS not in Batch.decode(pack(wire)).arrays()
    for bad, reason in ((3, "over the batch's B=2"), (-1, "outside")):
        wire["demo_windows"] = bad
        with pytest.raises(ProtocolError, match=reason):
            Batch.decode(pack(wire))
