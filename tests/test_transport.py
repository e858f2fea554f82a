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
