"""WindowSampler: batch contract, misaligned pairs that never share a frame, thread safety."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vtt.replay import NotEnoughData, SequenceStore, WindowSampler

S = 4
A = 2
IMAGE = (3, 2, 2)  # as tests/replay/conftest.py


def check_misaligned(rt, batch, ends, require_other_episode):
    """rgb/action/reward/done from one valid window, wrench+contact from another valid window
    that shares no frame with it."""
    aligned_view = {
        "rgb": batch["rgb"], "action": batch["action"], "reward": batch["reward"],
        "done": batch["done"],
    }
    e, p = rt.decode_rgb(batch["rgb"])
    # The vision half is a proper window: check it with its own (aligned) tactile values.
    aligned_view["wrench"] = np.stack(
        [e, p, *(np.zeros_like(e),) * 4], axis=-1
    ).astype(np.float32)
    aligned_view["contact"] = (p % 2).astype(np.float32)
    rt.check_window_batch(aligned_view, S, A, ends)
    te, tp = batch["wrench"][..., 0].astype(int), batch["wrench"][..., 1].astype(int)
    assert (te == te[:, :1]).all() and rt.window_positions_ok(tp, S)
    for i in range(len(te)):
        assert tp[i, -1] <= ends[int(te[i, 0])][0]
    np.testing.assert_array_equal(batch["contact"], tp % 2)
    same = te[:, 0] == e[:, 0]
    if require_other_episode:
        assert not same.any()
    overlap = same & (np.abs(tp[:, -1] - p[:, -1]) <= S)
    assert not overlap.any(), "a misaligned pair shares frames"


def test_batch_contract_dtypes_and_shapes(rt):
    store = SequenceStore(100, A, seq_len=S, image_shape=IMAGE)
    rt.write_episode(store, (0, 0), 0, 20)
    sampler = WindowSampler(store, S, seed=0)
    for batch in (sampler.sample(7), sampler.sample_misaligned(7)):
        assert set(batch) == {"rgb", "wrench", "contact", "action", "reward", "done"}
        shapes = {k: (v.dtype.name, v.shape) for k, v in batch.items()}
        assert shapes == {
            "rgb": ("uint8", (7, S + 1, *IMAGE)), "wrench": ("float32", (7, S + 1, 6)),
            "contact": ("float32", (7, S + 1)), "action": ("float32", (7, S, A)),
            "reward": ("float32", (7, S)), "done": ("float32", (7, S)),
        }
    with pytest.raises(ValueError, match="batch_size"):
        sampler.sample(0)
    with pytest.raises(ValueError, match="seq_len"):
        WindowSampler(store, S + 1)


def test_same_seed_same_batches(rt):
    store = SequenceStore(100, A, seq_len=S, image_shape=IMAGE)
    for e in range(3):
        rt.write_episode(store, (0, e), e, 15)
    a, b = WindowSampler(store, S, seed=5), WindowSampler(store, S, seed=5)
    for _ in range(3):
        np.testing.assert_array_equal(a.sample(9)["rgb"], b.sample(9)["rgb"])
        np.testing.assert_array_equal(
            a.sample_misaligned(9)["wrench"], b.sample_misaligned(9)["wrench"]
        )


@pytest.mark.parametrize("lengths", [[12, 30, 7, 5], [40, 4], [200, 5]])
def test_misaligned_pairs_come_from_other_episodes(rt, lengths):
    store = SequenceStore(400, A, seq_len=S, image_shape=IMAGE)
    ends = {}
    for e, n in enumerate(lengths):
        how = "truncated" if e % 2 else "terminated"
        rt.write_episode(store, (e, e), e, n, end=how)
        ends[e] = (n, how)
    sampler = WindowSampler(store, S, seed=2)
    for _ in range(5):
        check_misaligned(rt, sampler.sample_misaligned(128), ends, require_other_episode=True)


def test_misaligned_in_one_episode_are_far_apart(rt):
    store = SequenceStore(100, A, seq_len=S, image_shape=IMAGE)
    rt.write_episode(store, (0, 0), 0, 2 * S + 2)  # windows end at 1..2S+2: few disjoint pairs
    sampler = WindowSampler(store, S, seed=0)
    for _ in range(5):
        check_misaligned(rt, sampler.sample_misaligned(64), {0: (2 * S + 2, "terminated")},
                         require_other_episode=False)


def test_misaligned_needs_two_disjoint_windows(rt):
    store = SequenceStore(100, A, seq_len=S, image_shape=IMAGE)
    rt.write_episode(store, (0, 0), 0, S)  # S windows, all sharing the reset frame
    with pytest.raises(NotEnoughData, match="share no frame"):
        WindowSampler(store, S, seed=0).sample_misaligned(4)


def test_sampling_while_another_thread_writes(rt):
    store = SequenceStore(60, A, seq_len=S, image_shape=IMAGE)
    rt.write_episode(store, (0, 0), 0, 10)
    done = threading.Event()
    errors = []

    def writer():
        try:
            for e in range(1, 200):
                rt.write_episode(store, (0, e), e, 9, chunk=3)
        except Exception as exc:  # surfaced below
            errors.append(exc)
        finally:
            done.set()

    thread = threading.Thread(target=writer)
    thread.start()
    sampler = WindowSampler(store, S, seed=0)
    ends = {e: (9 if e else 10, "terminated") for e in range(200)}
    batches = 0
    while not done.is_set() or batches < 3:
        batch = sampler.sample(32)
        # windows of the episode being written may be sampled: positions <= what was written
        e, p = rt.decode_rgb(batch["rgb"])
        assert (e == e[:, :1]).all() and rt.window_positions_ok(p, S)
        np.testing.assert_array_equal(batch["wrench"][..., 1], p)
        np.testing.assert_array_equal(batch["action"][..., 1], p[:, :-1])
        batches += 1
    thread.join(timeout=30)
    assert not errors
    rt.check_window_batch(sampler.sample(64), S, A, ends)


def test_sampling_into_reused_buffers(rt):
    store = SequenceStore(100, A, seq_len=S, image_shape=IMAGE)
    for e in range(3):
        rt.write_episode(store, (0, e), e, 15)
    fresh, reuse = WindowSampler(store, S, seed=4), WindowSampler(store, S, seed=4)
    buffers = reuse.empty_batch(16)
    for _ in range(3):
        want = fresh.sample(16)
        got = reuse.sample(16, out=buffers)
        assert got is buffers
        for k in want:
            np.testing.assert_array_equal(got[k], want[k])
        want = fresh.sample_misaligned(16)
        got = reuse.sample_misaligned(16, out=buffers)
        for k in want:
            np.testing.assert_array_equal(got[k], want[k])
    with pytest.raises(ValueError, match="out\\['rgb'\\]"):
        reuse.sample(8, out=buffers)  # wrong batch size
    with pytest.raises(ValueError, match="out\\['wrench'\\]"):
        reuse.sample(16, out={**buffers, "wrench": buffers["wrench"].astype(np.float64)})
