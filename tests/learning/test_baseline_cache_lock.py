"""The random baseline's cache lock: a run that reaches its final evaluation while another
steps the same random episodes waits for that one's entry; a stop ends the wait."""

from __future__ import annotations

import threading
import time

from vtt.learning import baseline_cache


def test_a_second_computer_waits_for_the_first_ones_entry(tmp_path):
    order: list[str] = []
    first_holds = threading.Event()

    def first() -> None:
        with baseline_cache.computing(tmp_path, "k") as held:
            assert held
            first_holds.set()
            time.sleep(0.6)
            baseline_cache.save(tmp_path, "k", {"random_success_rate": 0.25})
            order.append("saved")

    t = threading.Thread(target=first)
    t.start()
    first_holds.wait(5)
    with baseline_cache.computing(tmp_path, "k", poll_s=0.05) as held:
        order.append("second in")
        assert held and baseline_cache.load(tmp_path, "k")["random_success_rate"] == 0.25
    t.join()
    assert order == ["saved", "second in"]


def test_a_stop_ends_the_wait_without_the_lock(tmp_path):
    stop, release = threading.Event(), threading.Event()
    holding = threading.Event()

    def holder() -> None:
        with baseline_cache.computing(tmp_path, "k"):
            holding.set()
            release.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    holding.wait(5)
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    with baseline_cache.computing(tmp_path, "k", stop=stop, poll_s=0.05) as held:
        assert not held and time.monotonic() - t0 < 5
    release.set()
    t.join()
    with baseline_cache.computing(tmp_path, "k") as held:  # free again
        assert held
