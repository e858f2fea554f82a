"""`services.launch.children.stop_in_order`: the one stop order of `vtt up`, the process
harness and the experiment runner, on real processes."""

from __future__ import annotations

import subprocess
import sys
import time

from services.launch.children import stop_in_order

# a child that says when it got SIGTERM (and exits), or ignores it
POLITE = ("import signal, sys, time\n"
          "def bye(*_):\n    print('term', time.monotonic(), flush=True); sys.exit(0)\n"
          "signal.signal(signal.SIGTERM, bye); print('ready', flush=True); time.sleep(120)")
STUBBORN = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('ready', flush=True); time.sleep(120)")


def _start(code: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_groups_stop_in_order_and_a_stubborn_member_is_killed_after_the_timeout():
    first, stubborn, last = _start(POLITE), _start(STUBBORN), _start(POLITE)
    said: list[str] = []
    try:
        t0 = time.monotonic()
        codes = stop_in_order([[("first", first), ("stubborn", stubborn)], [("last", last)]],
                              timeout_s=1.0, say=said.append)
        took = time.monotonic() - t0
        t_first = float(first.stdout.readline().split()[1])
        t_last = float(last.stdout.readline().split()[1])
    finally:
        for p in (first, stubborn, last):
            if p.poll() is None:
                p.kill()
            p.stdout.close()
    assert codes == {"first": 0, "stubborn": -9, "last": 0}
    # the second group got its SIGTERM only once the first had gone, stubborn one included
    assert t_last - t_first >= 0.9
    assert 1.0 <= took < 5.0
    assert said == [f"killing stubborn (pid {stubborn.pid}): not stopped after 1s"]


def test_kill_now_kills_at_once():
    stubborn = _start(STUBBORN)
    try:
        t0 = time.monotonic()
        codes = stop_in_order([[("stubborn", stubborn)]], timeout_s=60.0, kill_now=lambda: True)
        took = time.monotonic() - t0
    finally:
        if stubborn.poll() is None:
            stubborn.kill()
        stubborn.stdout.close()
    assert codes == {"stubborn": -9} and took < 5.0
