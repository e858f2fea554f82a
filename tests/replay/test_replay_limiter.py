"""RateLimiter: Reverb's SampleToInsertRatio invariant under threads; waits always time out."""

from __future__ import annotations

import threading
import time

import pytest

from vtt.replay import RateLimiter


def test_min_size_only():
    for spi in (None, 0):
        lim = RateLimiter(5, spi)
        assert not lim.can_sample(1)
        lim.insert(4)
        assert not lim.can_sample(1) and lim.can_insert(10_000)
        lim.insert(1)
        assert lim.can_sample(1_000_000)
        lim.sample(1_000_000)
        assert lim.can_sample(1) and lim.can_insert(1)


def test_ratio_bounds_single_thread():
    lim = RateLimiter(min_size=10, samples_per_insert=2.0, error_buffer=6.0)
    assert (lim.min_diff, lim.max_diff) == (14.0, 26.0)
    lim.insert(9)
    assert not lim.can_sample(1) and lim.can_insert(1)
    lim.insert(1)  # stage 2: diff = 20
    assert lim.can_sample(6) and not lim.can_sample(7)  # 20 - 7 < 14
    assert lim.can_insert(3) and not lim.can_insert(4)  # 20 + 8 > 26
    lim.sample(6)
    assert not lim.can_sample(1) and lim.can_insert(6)
    assert lim.state()["diff"] == 14.0


def test_constructor_rejects_bad_values():
    with pytest.raises(ValueError, match="min_size"):
        RateLimiter(0, 1.0, 2.0)
    with pytest.raises(ValueError, match="error_buffer"):
        RateLimiter(10, 4.0, 2.0)  # < max(1, spi): would block both sides
    with pytest.raises(ValueError, match="error_buffer is required"):
        RateLimiter(10, 4.0)
    with pytest.raises(ValueError, match="samples_per_insert"):
        RateLimiter(10, -1.0, 2.0)


def test_waits_time_out_and_need_a_timeout():
    lim = RateLimiter(3, 1.0, 2.0)
    t0 = time.monotonic()
    assert lim.wait_can_sample(1, timeout=0.05) is False
    assert lim.try_sample(1, timeout=0.05) is False
    lim.insert(3)  # diff 3 = max_diff - 2 ... max_diff = 5
    lim.insert(2)
    assert lim.wait_can_insert(1, timeout=0.05) is False
    assert lim.try_insert(1, timeout=0.05) is False
    assert time.monotonic() - t0 < 2.0
    for bad in (None, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="timeout"):
            lim.wait_can_sample(1, bad)
        with pytest.raises(ValueError, match="timeout"):
            lim.try_insert(1, bad)
    with pytest.raises(ValueError, match="count"):
        lim.insert(-1)


def test_waiter_wakes_on_insert_and_close():
    lim = RateLimiter(2, 1.0, 4.0)
    got = []
    t = threading.Thread(target=lambda: got.append(lim.wait_can_sample(1, timeout=10)))
    t.start()
    time.sleep(0.05)
    lim.insert(2)
    t.join(timeout=5)
    assert got == [True]

    lim2 = RateLimiter(2, 1.0, 4.0)
    t = threading.Thread(target=lambda: got.append(lim2.wait_can_sample(1, timeout=10)))
    t.start()
    time.sleep(0.05)
    lim2.close()
    t.join(timeout=5)
    assert got == [True, True] and not t.is_alive()


@pytest.mark.parametrize("chunk,batch", [(1, 1), (4, 8)])
def test_ratio_holds_under_concurrent_threads(chunk, batch):
    spi, min_size, eb = 2.0, 20, 24.0
    lim = RateLimiter(min_size, spi, eb)
    violations = []
    stop = threading.Event()

    def check():
        s = lim.state()
        if s["inserts"] >= min_size:
            d = spi * (s["inserts"] - min_size) - s["samples"]
            # The insert that completes stage 1 may overshoot by spi*(chunk-1).
            if not (-eb <= d <= eb + spi * (chunk - 1)):
                violations.append(s)

    def inserter():
        for _ in range(150 // chunk):
            assert lim.try_insert(chunk, timeout=5.0)
            check()

    def sampler():
        while not stop.is_set():
            if lim.try_sample(batch, timeout=0.05):
                check()

    def monitor():
        while not stop.is_set():
            check()
            time.sleep(0.0005)

    threads = [threading.Thread(target=inserter) for _ in range(2)]
    helpers = [threading.Thread(target=sampler) for _ in range(2)]
    helpers.append(threading.Thread(target=monitor))
    for t in threads + helpers:
        t.start()
    for t in threads:
        t.join(timeout=30)
    stop.set()
    for t in helpers:
        t.join(timeout=5)
    assert not any(t.is_alive() for t in threads + helpers)
    assert lim.inserts == 2 * (150 // chunk) * chunk
    assert violations == []
    # the samplers kept up: the learner got close to its ratio
    assert lim.samples >= spi * (lim.inserts - min_size) - eb


def test_unsample_and_max_sample():
    lim = RateLimiter(min_size=1, samples_per_insert=1.0, error_buffer=10.0)
    assert lim.max_sample == 20.0
    assert RateLimiter(min_size=1).max_sample == float("inf")
    lim.insert(5)
    assert lim.try_sample(12, 0.0) and lim.samples == 12
    assert not lim.can_sample(4)
    lim.unsample(12)  # the batch could not be served: the samples are taken back
    assert lim.samples == 0 and lim.can_sample(12)
    lim.unsample(3)  # never below zero
    assert lim.samples == 0
