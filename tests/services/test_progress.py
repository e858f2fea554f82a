"""The silence warnings and peer log behind the services' visibility (a fake clock)."""

from __future__ import annotations

import logging

import pytest

from services.progress import PeerLog, Rate, Silence


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_silence_warns_once_per_limit_and_once_when_heard_again(caplog):
    clock, log = Clock(), logging.getLogger("t.silence")
    s = Silence("acks", 10.0, log, hint="check it", clock=clock)
    with caplog.at_level(logging.WARNING, "t.silence"):
        clock.t += 9
        assert not s.check()
        clock.t += 2
        assert s.check(detail="3 waiting")
        clock.t += 5
        assert s.check()  # still silent, but warned 5 s ago: no second line yet
        clock.t += 6
        assert s.check()
        s.heard()
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["no acks for 11 s (3 waiting): check it", "no acks for 22 s: check it",
                     "acks again after 22 s of silence"]
    assert s.warnings == 2


def test_silence_with_nothing_pending_is_expected():
    clock = Clock()
    s = Silence("acks", 10.0, logging.getLogger("t.idle"), clock=clock)
    clock.t += 60
    assert not s.check(pending=False)  # nothing was waiting: not a silence
    clock.t += 5
    assert not s.check()
    clock.t += 6
    assert s.check()
    with pytest.raises(ValueError):
        Silence("acks", 0, logging.getLogger("t.bad"))


def test_peer_log_counts_joins_and_leaves_once(caplog):
    peers = PeerLog("actor", logging.getLogger("t.peers"))
    with caplog.at_level(logging.INFO, "t.peers"):
        peers.update("vtt/run/alive/actor/a0", True)
        peers.update("vtt/run/alive/actor/a0", True)  # liveliness history repeats it
        peers.update("vtt/run/alive/actor/a1", True)
        peers.update("vtt/run/alive/actor/a0", False)
    assert [r.getMessage() for r in caplog.records] == [
        "actor a0 joined (1 alive)", "actor a1 joined (2 alive)", "actor a0 left (1 alive)"]
    assert len(peers) == 1


def test_rate_covers_the_interval_since_the_last_call():
    clock = Clock()
    rate = Rate(start=90.0, clock=clock)
    assert rate(50) == pytest.approx(5.0)
    clock.t += 2
    assert rate(70) == pytest.approx(10.0)
