"""The actor service's outbox (backpressure, acks, resends, expedited resends)."""

from __future__ import annotations

import threading
import time

import pytest

from services.actor.outbox import Outbox


def test_outbox_backpressure_ack_and_resend():
    box = Outbox(capacity=2, resend_after_s=0.05)
    stop = threading.Event()
    assert box.put(1, b"a", stop, episode=7) and box.put(2, b"b", stop, episode=7)
    done = []
    t = threading.Thread(target=lambda: done.append(box.put(3, b"c", stop, episode=8)))
    t.start()
    time.sleep(0.2)
    assert not done, "put must block while the outbox is full"
    assert box.ack(1)
    t.join(2)
    assert done == [True] and len(box) == 2
    assert not box.ack(1), "a repeated ack is harmless"
    time.sleep(0.06)
    assert [s for s, _ in box.due()] == [2, 3], "resend oldest first"
    assert box.resends == 2 and box.due() == []
    assert box.has_earlier(8, 4) and not box.has_earlier(7, 2)
    assert box.drop_episode(8) == 1 and box.pending() == [2]
    stop.set()
    box.put(4, b"d", stop)
    assert not box.put(5, b"e", stop), "a stopped put returns False instead of blocking"
    assert box.put(5, b"e", force=True) and len(box) == 3, "force holds it over capacity"
    with pytest.raises(ValueError):
        Outbox(capacity=0)


def test_outbox_expedites_an_episodes_earlier_chunks_after_an_unknown_episode_nack():
    box = Outbox(capacity=8, resend_after_s=1.0, max_backoff=8)
    for seq in (1, 2, 3):
        box.put(seq, b"x", episode=7)
    box.put(4, b"y", episode=9)
    t = time.monotonic()
    for k in range(1, 4):  # three resends: each chunk's next wait is 8 s
        assert len(box.due(now=t + 2 ** k)) == 4
    now = t + 8.5
    assert box.due(now=now) == []
    assert box.expedite(7, 3) == 2  # seq 3 was nacked: 1 and 2 go now, 3 and 4 wait
    assert [s for s, _ in box.due(now=now)] == [1, 2]
    assert box.due(now=now + 1.5) == []  # the backoff starts over: 2 s to the next, not 8
    assert [s for s, _ in box.due(now=now + 2.0)] == [1, 2]
