"""Misaligned pairs: a fixed number of random draws per batch whatever the buffer holds (no
rejection loop), partners exactly uniform among the admissible ones, a clear error when the
buffer cannot supply any pair."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from vtt.replay import NotEnoughData, SequenceStore, WindowSampler

S = 4
A = 2
IMAGE = (3, 2, 2)


class CountingRng:
    """A real numpy Generator that counts the calls drawing window indices."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.calls = 0

    def integers(self, *args, **kwargs):
        self.calls += 1
        return self.rng.integers(*args, **kwargs)


def store_with(rt, lengths, capacity=None) -> SequenceStore:
    store = SequenceStore(capacity or sum(lengths) + 16, A, seq_len=S, image_shape=IMAGE)
    for e, n in enumerate(lengths):
        rt.write_episode(store, (e, e), e, n, chunk=25)
    return store


@pytest.mark.parametrize("lengths", [[2000, 3], [2000, 1], [S + 2], [2 * S + 1], [50] * 20,
                                     [S, S, S]])
def test_misaligned_takes_a_fixed_number_of_draws(rt, lengths):
    """One draw for the vision windows, one for their partners (and, with one short episode,
    one to redraw vision windows that have no partner): never a loop of redraws. The old
    sampler redrew for 8 rounds when one episode held nearly every window."""
    store = store_with(rt, lengths)
    sampler = WindowSampler(store, S, seed=0)
    sampler.rng = CountingRng(0)
    for _ in range(4):
        before = sampler.rng.calls
        batch = sampler.sample_misaligned(256)
        assert sampler.rng.calls - before <= 3
        e, p = rt.decode_rgb(batch["rgb"])
        te, tp = batch["wrench"][..., 0].astype(int), batch["wrench"][..., 1].astype(int)
        same = te[:, -1] == e[:, -1]
        if len(lengths) > 1:
            assert not same.any()
        assert not (same & (np.abs(tp[:, -1] - p[:, -1]) <= S)).any()


def test_partners_are_uniform_among_the_admissible(rt):
    store = store_with(rt, [6, 3, 1])  # windows: 6 + 3 + 1
    sampler = WindowSampler(store, S, seed=1)
    pairs: Counter = Counter()
    for _ in range(40):
        b = sampler.sample_misaligned(1000)
        e = rt.decode_rgb(b["rgb"])[0][:, -1]
        te, tp = b["wrench"][:, -1, 0].astype(int), b["wrench"][:, -1, 1].astype(int)
        pairs.update(zip(e.tolist(), te.tolist(), tp.tolist(), strict=True))
    windows = {0: 6, 1: 3, 2: 1}
    for ve in windows:
        partners = {(te, tp): n for (v, te, tp), n in pairs.items() if v == ve}
        expect = [(te, tp) for te in windows if te != ve for tp in range(1, windows[te] + 1)]
        assert sorted(partners) == sorted(expect)
        total = sum(partners.values())
        for n in partners.values():  # each admissible partner equally likely
            assert abs(n / total - 1 / len(expect)) < 0.2 / len(expect)


def test_one_episode_partners_far_apart_and_uniform(rt):
    t = 2 * S + 1  # windows 1..T; vision S+1 has no partner (redrawn)
    store = store_with(rt, [t])
    sampler = WindowSampler(store, S, seed=2)
    pairs: Counter = Counter()
    for _ in range(20):
        b = sampler.sample_misaligned(1000)
        p = rt.decode_rgb(b["rgb"])[1][:, -1]
        tp = b["wrench"][:, -1, 1].astype(int)
        pairs.update(zip(p.tolist(), tp.tolist(), strict=True))
    visions = Counter()
    for (p, tp), n in pairs.items():
        assert abs(p - tp) > S
        visions[p] += n
    eligible = [p for p in range(1, t + 1) if p - S - 1 >= 1 or t - p - S >= 1]
    assert sorted(visions) == eligible  # uniform over the windows that have a partner
    for n in visions.values():
        assert abs(n / 20_000 - 1 / len(eligible)) < 0.2 / len(eligible)


def test_a_buffer_without_disjoint_windows_says_why(rt):
    store = store_with(rt, [S + 1])  # every window shares a frame with every other
    with pytest.raises(NotEnoughData, match=rf"{S + 1} steps; it needs at least {S + 2}"):
        WindowSampler(store, S, seed=0).sample_misaligned(8)
    rt.write_episode(store, (9, 9), 9, 1)  # a second episode: pairs across the two
    batch = WindowSampler(store, S, seed=0).sample_misaligned(8)
    assert batch["rgb"].shape[0] == 8
