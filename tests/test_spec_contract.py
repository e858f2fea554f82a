"""One contract: the library's (`vtt.spec`) and the wire's copy of it (`proto`, which imports
no library code) name the same batch arrays with the same dtypes and the same frame and wrench
sizes, and the replay's batches are built to it."""

from __future__ import annotations

import numpy as np

from proto.limits import DEFAULT_LIMITS
from proto.messages import _BATCH_DTYPES, BATCH_KEYS, DEMO_WINDOWS
from vtt import spec
from vtt.replay.store import SequenceStore


def test_the_wire_carries_the_library_contract():
    assert BATCH_KEYS == spec.BATCH_KEYS
    assert DEMO_WINDOWS == spec.DEMO_WINDOWS
    assert tuple(DEFAULT_LIMITS.image_shape) == spec.IMAGE_SHAPE
    assert DEFAULT_LIMITS.wrench_dim == spec.WRENCH_DIM
    shapes = spec.batch_shapes(2, 3, 4)
    assert {k: np.dtype(d).name for k, (_, d) in shapes.items()} == _BATCH_DTYPES


def test_the_store_builds_batches_of_the_contract():
    store = SequenceStore(capacity_steps=64, seq_len=3, action_dim=4)
    assert store.batch_shapes(2) == spec.batch_shapes(2, 3, 4)
    assert spec.batch_shapes(2, 3, 4)["rgb"][0] == (2, 4, *spec.IMAGE_SHAPE)
