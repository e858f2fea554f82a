"""Zenoh sessions from ZenohConfig: two real sessions on loopback exchange a message."""

import threading

from services.transport import ZenohConfig, open_session


def test_loopback_sessions_talk(port):
    a = open_session(ZenohConfig.loopback_listener(port))
    b = open_session(ZenohConfig.loopback_client(port))
    got = threading.Event()
    received = []

    def on_sample(sample):
        received.append(sample.payload.to_bytes())
        got.set()

    sub = a.declare_subscriber("vtt/test/ping", on_sample)
    try:
        for _ in range(50):
            b.put("vtt/test/ping", b"hello")
            if got.wait(0.1):
                break
        assert received and received[0] == b"hello"
    finally:
        sub.undeclare()
        b.close()
        a.close()


def test_in_process_session_delivers_locally():
    s = open_session()
    received = []
    done = threading.Event()
    sub = s.declare_subscriber("vtt/test/local", lambda smp: (received.append(1), done.set()))
    try:
        s.put("vtt/test/local", b"x")
        assert done.wait(2.0)
    finally:
        sub.undeclare()
        s.close()


# Two processes of one host exchange 200 KB messages; the sender then lists its threads that
# run under a real-time policy (Zenoh's shared-memory watchdogs are SCHED_FIFO).
RT_THREADS_AFTER_BIG_MESSAGES = """
import os, subprocess, sys, time
from pathlib import Path
os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # not the parent's policy
from services.transport import ZenohConfig, open_session
from tests.conftest import free_port
shm = sys.argv[1] == "1"
port = free_port()
peer = subprocess.Popen([sys.executable, "-c", f'''
import time
from services.transport import ZenohConfig, open_session
s = open_session(ZenohConfig(listen=["tcp/127.0.0.1:{port}"], shared_memory={shm}))
sub = s.declare_subscriber("t/**", lambda x: None)
time.sleep(6)
s.close()
'''])
time.sleep(2.5)
s = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"], shared_memory=shm))
time.sleep(0.5)
pub = s.declare_publisher("t/x")
for _ in range(5):
    pub.put(b"x" * 200_000)
    time.sleep(0.2)
rt = [(t / "comm").read_text().strip() for t in Path("/proc/self/task").iterdir()
      if os.sched_getscheduler(int(t.name)) in (os.SCHED_FIFO, os.SCHED_RR)]
print("RT", sorted(rt))
s.close()
peer.wait()
"""


def test_sessions_start_no_real_time_threads_unless_shared_memory_is_asked_for():
    import subprocess
    import sys

    def rt_threads(shm: bool) -> str:
        proc = subprocess.run([sys.executable, "-c", RT_THREADS_AFTER_BIG_MESSAGES,
                               "1" if shm else "0"], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stdout.strip().splitlines()[-1]

    assert rt_threads(False) == "RT []"
    assert "Watchdog" in rt_threads(True)  # the threads the default keeps away
