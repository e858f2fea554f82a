"""SequenceStore: windows within episodes, FIFO eviction, ring wraparound, input checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtt.replay import NotEnoughData, SequenceStore, UnknownEpisode, WindowSampler

S = 4
A = 3
IMAGE = (3, 2, 2)  # as tests/replay/conftest.py


def make(capacity=200, reserve=None, seq_len=S):
    return SequenceStore(capacity, A, seq_len=seq_len, image_shape=IMAGE, frame_reserve=reserve)


def all_windows(rt, store, rng, draws=4000):
    """The set of (episode, last position) of windows seen in many draws."""
    batch = WindowSampler(store, seed=int(rng.integers(1 << 30))).sample(draws)
    e, p = rt.decode_rgb(batch["rgb"])
    return set(zip(e[:, 0].tolist(), p[:, -1].tolist(), strict=True))


@settings(max_examples=100, deadline=None, database=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    capacity=st.integers(12, 90),
    reserve=st.integers(1, 20),
    actors=st.integers(1, 4),
)
def test_interleaved_actors_windows_stay_inside_episodes(rt, seed, capacity, reserve, actors):
    """Random interleaved chunks from several actors, random lengths (some shorter than S+1
    frames), both endings, unfinished episodes, a small ring that wraps and evicts."""
    rng = np.random.default_rng(seed)
    store = make(capacity, reserve)
    ends: dict[int, tuple[int, str | None]] = {}
    begun: list[tuple] = []  # keys in begin order
    current: dict[int, tuple] = {}  # actor -> (key, e, next position, length, ending)
    next_e = 0
    for _ in range(int(rng.integers(10, 60))):
        a = int(rng.integers(actors))
        if a not in current:
            e, next_e = next_e, next_e + 1
            key = (a, e)
            length = int(rng.integers(1, 3 * S))
            how = ["terminated", "truncated"][int(rng.integers(2))]
            rt.begin(store, key, e)
            begun.append(key)
            current[a] = (key, e, 1, length, how)
            ends[e] = (0, None)
        key, e, p, length, how = current[a]
        k = min(int(rng.integers(1, 6)), length - p + 1)
        last = p + k - 1 == length
        try:
            rt.append(store, key, e, p, k, how if last else None)
        except UnknownEpisode:
            assert store.episode_length(key) is None  # evicted: it outgrew the store
            del current[a]
            continue
        ends[e] = (p + k - 1, how if last else None)
        assert store.episode_length(key) == p + k - 1
        if last:
            del current[a]
        else:
            current[a] = (key, e, p + k, length, how)

        assert store.num_steps <= capacity
        resident = [store.episode_length(k_) is not None for k_ in begun]
        # FIFO: the evicted episodes are a prefix of the begin order.
        assert resident == sorted(resident)
        assert store.num_episodes == sum(resident)
        assert store.num_steps == sum(store.episode_length(k_) or 0 for k_ in begun)

    expected = {
        (k_[1], last)
        for k_ in begun
        if (n := store.episode_length(k_)) is not None
        for last in range(1, n + 1)
    }
    assert store.num_windows == len(expected)
    if not expected:
        with pytest.raises(NotEnoughData):
            WindowSampler(store, S, seed=0).sample(4)
        return
    batch = WindowSampler(store, S, seed=seed).sample(64)
    rt.check_window_batch(batch, S, A, ends)
    assert all_windows(rt, store, rng, draws=40 * len(expected)) == expected


def test_uniform_over_windows(rt):
    store = make(500)
    for e, n in enumerate([5, 12, 21]):  # one window per step: 38 windows
        rt.write_episode(store, (0, e), e, n)
    assert store.num_windows == 38
    batch = WindowSampler(store, S, seed=1).sample(38_000)
    e, p = rt.decode_rgb(batch["rgb"])
    _, counts = np.unique(e[:, 0] * 1000 + p[:, -1], return_counts=True)
    assert len(counts) == 38
    assert counts.min() > 800 and counts.max() < 1200  # expected 1000, sd ~31


def test_episode_start_is_padded_as_slac_pads_it(rt):
    store = make(100)
    rt.begin(store, (0, 1), 1)
    assert store.num_windows == 0  # a reset frame alone: no step, no window
    with pytest.raises(NotEnoughData):
        WindowSampler(store, S).sample(1)
    rt.append(store, (0, 1), 1, 1, 2)  # two steps, unfinished
    assert store.num_windows == 2 and store.episode_finished((0, 1)) is False
    batch = WindowSampler(store, S, seed=0).sample(64)
    rt.check_window_batch(batch, S, A, {1: (2, None)})
    _, p = rt.decode_rgb(batch["rgb"])
    first = p[:, -1] == 1  # the window of the first step: the reset frame S times, then frame 1
    assert first.any() and (~first).any()
    np.testing.assert_array_equal(p[first], [[0] * S + [1]] * int(first.sum()))
    assert (batch["action"][first, :-1] == 0).all() and (batch["action"][first, -1] != 0).any()
    assert (batch["reward"][first, :-1] == 0).all() and (batch["reward"][first, -1] == 1).all()


def test_eviction_drops_whole_oldest_episodes_and_keeps_newest(rt):
    store = make(35)
    for e in range(10):
        rt.write_episode(store, (0, e), e, 10)
    assert [store.episode_length((0, e)) for e in range(10)] == [None] * 7 + [10] * 3
    assert store.num_steps == 30 and store.num_episodes == 3
    assert store.was_evicted((0, 0)) and store.episodes_evicted == 7
    ends = {e: (10, "terminated") for e in range(7, 10)}
    batch = WindowSampler(store, S, seed=0).sample(256)
    rt.check_window_batch(batch, S, A, ends)
    assert set(np.unique(batch["wrench"][..., 0]).tolist()) == {7.0, 8.0, 9.0}
    with pytest.raises(UnknownEpisode, match="evicted"):
        rt.append(store, (0, 0), 0, 11, 1)


def test_unfinished_oldest_episode_is_evicted(rt):
    store = make(30)
    rt.begin(store, ("slow", 0), 100)
    rt.append(store, ("slow", 0), 100, 1, 6)
    for e in range(4):
        rt.write_episode(store, ("fast", e), e, 8)
    assert store.episode_length(("slow", 0)) is None
    with pytest.raises(UnknownEpisode):
        rt.append(store, ("slow", 0), 100, 7, 1)
    assert store.num_steps <= 30


def test_episode_longer_than_store_evicts_itself(rt):
    store = make(20)
    rt.begin(store, (0, 0), 0)
    rt.append(store, (0, 0), 0, 1, 15)
    with pytest.raises(UnknownEpisode, match="longer than the store"):
        rt.append(store, (0, 0), 0, 16, 10)
    assert store.num_steps == 0 and store.num_windows == 0


def test_ring_wraparound_keeps_windows_intact(rt):
    store = make(40, reserve=3)  # a ring of 43 frame slots
    for e in range(23):  # 23 * 12 frames: the ring wraps six times
        rt.write_episode(store, (0, e), e, 11, chunk=4)
    windows = store._window[store._valid_ends()]
    assert (np.diff(windows, axis=1) < 0).any(), "no resident window straddles the ring end"
    ends = {e: (11, "terminated") for e in range(23)}
    rt.check_window_batch(WindowSampler(store, S, seed=3).sample(512), S, A, ends)


def test_frame_ring_binds_with_many_short_episodes(rt):
    store = make(20, reserve=2)  # 22 slots; episodes of 2 steps use 3 slots each
    for e in range(30):
        rt.write_episode(store, (0, e), e, 5 if e % 3 == 0 else 2)
    assert store.num_steps <= 20
    assert 3 * store.num_episodes + store.num_steps <= 22 + 3 * store.num_episodes
    assert store.num_windows == sum(store.episode_length((0, e)) or 0 for e in range(30))


def test_full_size_frames_round_trip():
    store = SequenceStore(64, 4)  # default (3, 84, 84) frames, S=8
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (13, 3, 84, 84), dtype=np.uint8)
    wrench = rng.normal(size=(13, 6)).astype(np.float32)
    action = rng.uniform(-1, 1, (12, 4)).astype(np.float32)
    store.begin_episode("ep", rgb[0], wrench[0], True)
    term = np.zeros(12, bool)
    term[-1] = True
    store.append("ep", rgb[1:], wrench[1:], np.ones(12), action, np.arange(12.0), term,
                 np.zeros(12, bool))
    assert store.num_windows == 12
    batch = WindowSampler(store, 8, seed=0).sample(64)
    assert batch["rgb"].shape == (64, 9, 3, 84, 84) and batch["rgb"].dtype == np.uint8
    for i in range(64):
        end = int(np.flatnonzero((rgb == batch["rgb"][i, -1]).all(axis=(1, 2, 3)))[0])
        frames = np.maximum(np.arange(end - 8, end + 1), 0)  # the reset frame pads the start
        real = frames[1:] != frames[:-1]
        np.testing.assert_array_equal(batch["rgb"][i], rgb[frames])
        np.testing.assert_array_equal(batch["wrench"][i], wrench[frames])
        np.testing.assert_array_equal(batch["action"][i][real], action[frames[1:][real] - 1])
        assert (batch["action"][i][~real] == 0).all()
        np.testing.assert_array_equal(batch["reward"][i], np.where(real, frames[1:] - 1.0, 0))
        np.testing.assert_array_equal(batch["done"][i], (real & (frames[1:] == 12)) * 1.0)
    assert store.nbytes >= store.capacity_frames * 3 * 84 * 84


def test_bad_input_raises_value_error(rt):
    store = make(50)
    rgb0, w0 = rt.frame_rgb(0, [0])[0], np.zeros(6, np.float32)
    with pytest.raises(ValueError, match="rgb0 must be uint8"):
        store.begin_episode("a", rgb0.astype(np.float32), w0, False)
    with pytest.raises(ValueError, match="wrench0 must have shape"):
        store.begin_episode("a", rgb0, np.zeros(5, np.float32), False)
    with pytest.raises(ValueError, match="hashable"):
        store.begin_episode(["a"], rgb0, w0, False)
    store.begin_episode("a", rgb0, w0, False)
    with pytest.raises(ValueError, match="already begun"):
        store.begin_episode("a", rgb0, w0, False)

    k = 3
    good = dict(
        rgb=rt.frame_rgb(0, np.arange(1, 4)), wrench=np.zeros((k, 6), np.float32),
        contact=np.zeros(k), action=np.zeros((k, A), np.float32), reward=np.zeros(k),
        terminated=np.zeros(k, bool), truncated=np.zeros(k, bool),
    )
    bad = [
        ("wrench", np.zeros((k, 6), np.float64), "wrench must be float32"),
        ("wrench", np.zeros((k + 1, 6), np.float32), "wrench must have shape"),
        ("action", np.zeros((k, A + 1), np.float32), "action must have shape"),
        ("action", np.full((k, A), np.nan, np.float32), "NaN"),
        ("reward", np.zeros(k + 1), "reward must have shape"),
        ("contact", np.full(k, 0.5), "0/1"),
        ("rgb", np.zeros((k, 3, 2, 3), np.uint8), "rgb must have shape"),
        ("rgb", np.zeros((k, 3, 2), np.uint8), "rgb must have shape"),
        ("terminated", np.array([True, False, False]), "only the last step"),
    ]
    for name, value, msg in bad:
        with pytest.raises(ValueError, match=msg):
            store.append("a", **{**good, name: value})
    assert store.episode_length("a") == 0  # nothing half-written
    with pytest.raises(UnknownEpisode, match="never begun"):
        store.append("b", **good)
    store.append("a", **{**good, "truncated": np.array([0, 0, 1])})
    with pytest.raises(ValueError, match="already ended"):
        store.append("a", **good)
    with pytest.raises(ValueError):
        SequenceStore(3, A, seq_len=8)
    with pytest.raises(ValueError):
        SequenceStore(100, 0)
