"""`services.role.RoleProcess`: what the process commands share around their service."""

from __future__ import annotations

import io
import signal
import time
import urllib.request

import pytest

from services.role import RoleProcess
from services.transport import ZenohConfig


@pytest.fixture
def keep_signals():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


def test_closers_run_last_first_each_despite_a_failure_then_the_error(port, keep_signals):
    ran = []
    out = io.StringIO()

    def failing():
        ran.append("b")
        raise OSError("disk gone")

    with (pytest.raises(OSError, match="disk gone"),
          RoleProcess("replay", ZenohConfig.loopback_listener(port), out=out) as proc):
        proc.closes(lambda: ran.append("a"))
        proc.closes(failing)
        proc.closes(lambda: ran.append("c"))
        session = proc.session
    assert ran == ["c", "b", "a"]
    assert session.is_closed()


def test_the_block_s_own_error_wins_over_a_closer_s(port, keep_signals):
    def failing():
        raise OSError("disk gone")

    with (pytest.raises(KeyError),
          RoleProcess("actor", ZenohConfig.loopback_listener(port), out=io.StringIO()) as proc):
        proc.closes(failing)
        raise KeyError("the run failed")


def test_serve_prints_ready_with_the_endpoint_and_progress_lines_until_exit(port,
                                                                           keep_signals):
    out = io.StringIO()
    with RoleProcess("learner", ZenohConfig.loopback_listener(port), out=out) as proc:
        proc.metrics.counter("probe", "a test counter").inc(3)
        proc.serve(0, "127.0.0.1", "learner ready run=r1", lambda: "progress line", 0.05)
        url = proc.http.url
        scraped = urllib.request.urlopen(url, timeout=5).read().decode()
        time.sleep(0.3)
        assert not proc.stop.is_set()
        signal.raise_signal(signal.SIGTERM)  # the stop event, not the default handler
        assert proc.stop.is_set()
    assert "vtt_learner_probe_total 3.0" in scraped
    lines = out.getvalue().splitlines()
    assert lines[0] == f"learner ready run=r1 metrics={url}"
    assert lines.count("progress line") >= 2
    after = len(out.getvalue())
    time.sleep(0.2)
    assert len(out.getvalue()) == after  # the progress line stopped with the block
