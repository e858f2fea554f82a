"""`vtt router` as a real subprocess: it routes, stops on SIGTERM with exit 0, refuses bad
configs in one line, and enforces deploy/zenohd/router-tls.json5 (mutual TLS: a client
without a certificate from the run's CA is refused; access control: a key the ACL denies to
the actor role is not delivered while an allowed one is). Certificates are made at test time
(openssl); every session is on 127.0.0.1, scouting off."""

from __future__ import annotations

import ctypes
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from services.launch.ports import free_port

REPO = Path(__file__).resolve().parents[2]
CLIENT_TLS = str(REPO / "deploy" / "zenohd" / "client-tls.json5")
ROUTER_TLS = str(REPO / "deploy" / "zenohd" / "router-tls.json5")
ROUTER_TCP = str(REPO / "deploy" / "zenohd" / "router.json5")
SYS_TGKILL = {"x86_64": 234, "aarch64": 131}.get(platform.machine())  # Linux syscall numbers


def _finish(zc: zenoh.Config, endpoint: str) -> zenoh.Config:
    zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "false")
    zc.insert_json5("connect/timeout_ms", "2000")
    return zc


def plain_client(endpoint: str) -> zenoh.Config:
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    return _finish(zc, endpoint)


def tls_client(endpoint: str, certs: Path, cn: str | None) -> zenoh.Config:
    """deploy/zenohd/client-tls.json5 as a service runs it, with certs/<cn>/ as its own
    certificate; `cn=None`: TLS that trusts the CA but has no certificate to present."""
    zc = zenoh.Config.from_file(CLIENT_TLS)
    tls = "transport/link/tls"
    zc.insert_json5(f"{tls}/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    if cn is None:
        zc.insert_json5(f"{tls}/enable_mtls", "false")
        zc.insert_json5(f"{tls}/connect_certificate", "null")
        zc.insert_json5(f"{tls}/connect_private_key", "null")
    else:
        zc.insert_json5(f"{tls}/connect_certificate", json.dumps(str(certs / cn / "cert.pem")))
        zc.insert_json5(f"{tls}/connect_private_key", json.dumps(str(certs / cn / "key.pem")))
    return _finish(zc, endpoint)


class Inbox:
    """Keys (and payloads) a subscriber received, with a wait."""

    def __init__(self):
        self.items: list[tuple[str, bytes]] = []
        self._cv = threading.Condition()

    def __call__(self, sample) -> None:
        with self._cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cv.notify_all()

    def received(self) -> list[str]:
        with self._cv:
            return [k for k, _ in self.items]

    def wait_for(self, key: str, payload: bytes | None = None, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while not any(k == key and (payload is None or p == payload) for k, p in self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True


def _until_delivered(sender, key: str, inbox: Inbox, timeout: float = 10.0) -> None:
    """Put on `key` until `inbox` gets it (a new subscription takes a moment to propagate);
    `sender`: a session, or a publisher declared on `key`."""
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        n += 1
        if isinstance(sender, zenoh.Publisher):
            sender.put(f"probe-{n}".encode())
        else:
            sender.put(key, f"probe-{n}".encode())
        if inbox.wait_for(key, f"probe-{n}".encode(), timeout=0.3):
            return
    raise AssertionError(f"{key} never delivered (got {inbox.received()})")


# ---------------------------------------------------------------------------- plain router


def test_router_routes_and_exits_0_on_sigterm(start_router):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = start_router(["--config", ROUTER_TCP, "--listen", endpoint])
    line = router.wait_up()
    assert f"listen={endpoint}" in line and "acl=on" in line, line
    a = zenoh.open(plain_client(endpoint))
    b = zenoh.open(plain_client(endpoint))
    try:
        inbox = Inbox()
        subs = [b.declare_subscriber("vtt/r1/chunks/*", inbox),
                b.declare_subscriber("outside/*", inbox)]
        _until_delivered(a, "vtt/r1/chunks/a0", inbox)
        # router.json5 routes only the vtt/ key space
        a.put("outside/key", b"x")
        a.put("vtt/r1/chunks/a0", b"marker")
        assert inbox.wait_for("vtt/r1/chunks/a0", b"marker")
        time.sleep(0.3)
        assert "outside/key" not in inbox.received()
        for sub in subs:
            sub.undeclare()
    finally:
        a.close()
        b.close()
    assert router.stop() == 0


def test_router_stops_on_a_sigterm_that_lands_on_a_zenoh_thread(start_router):
    """A process-wide SIGTERM (a supervisor's death, `kill`) may be handed to any thread; on
    one of Zenoh's, Python only marks the handler due and runs it when the main thread wakes.
    The router must still stop: here the signal goes to a non-main thread (tgkill)."""
    if SYS_TGKILL is None:
        pytest.skip(f"tgkill's syscall number is not known here ({platform.machine()})")
    router = start_router(["--listen", f"tcp/127.0.0.1:{free_port()}"])
    pid = router.proc.pid
    others = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
    assert others, "the router has no thread besides the main one"
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.syscall(SYS_TGKILL, pid, others[-1], int(signal.SIGTERM)) == 0
    assert router.proc.wait(timeout=15) == 0, router.text()


@pytest.mark.parametrize("args, code, words", [
    (["--set", "nonsense"], 2, "must look like KEY=JSON5"),
    (["--set", "transport/link/tls/listen_certificate=\"/nonexistent/cert.pem\"",
      "--set", "transport/link/tls/listen_private_key=\"/nonexistent/key.pem\"",
      "--listen", "tls/127.0.0.1:{port}"], 2, "TLS"),
    (["--listen", "tcp/127.0.0.1:{busy}"], 2, "127.0.0.1"),
])
def test_router_errors_are_one_line(args, code, words):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        fill = {"port": free_port(), "busy": busy.getsockname()[1]}
        argv = [a.format(**fill) for a in args]
        r = subprocess.run([sys.executable, "-m", "services.cli", "router", "--log", "off",
                            *argv], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vtt router: error: "), r.stderr
    assert words in lines[0], lines[0]
    assert ".rs:" not in lines[0]


# ---------------------------------------------------------------------------- TLS + ACL


@pytest.fixture
def tls_router(start_router, tls_settings):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    line = start_router(["--config", ROUTER_TLS, "--listen", endpoint, *tls_settings]).wait_up()
    assert "tls=on mtls=on acl=on" in line, line
    return endpoint.replace("127.0.0.1", "localhost")  # the certificate's name


def test_mtls_refuses_a_client_without_the_right_certificate(tls_router, certs):
    for who in (None, "impostor"):  # no certificate; CN=actor signed by another CA
        t = time.monotonic()
        with pytest.raises(zenoh.ZError):
            zenoh.open(tls_client(tls_router, certs, who)).close()
        assert time.monotonic() - t < 30
    for who in ("actor", "replay"):
        s = zenoh.open(tls_client(tls_router, certs, who))
        try:
            assert len(s.info.routers_zid()) == 1
        finally:
            s.close()


def test_acl_delivers_what_a_role_may_use_and_drops_the_rest(tls_router, certs):
    sessions = {who: zenoh.open(tls_client(tls_router, certs, cn)) for who, cn in (
        ("replay", "replay"), ("learner", "learner"), ("actor", "actor"),
        ("actor_sub", "actor"), ("stranger", "stranger"))}
    entities = []
    try:
        replay, learner, actor, actor_sub, stranger = (sessions[k] for k in (
            "replay", "learner", "actor", "actor_sub", "stranger"))
        # actor -> replay: its chunks arrive (through a declared publisher, as the actor
        # sends them: it needs the replay's subscriber declaration); forged announcements,
        # acks and other keys do not
        at_replay = Inbox()
        entities.append(replay.declare_subscriber("vtt/r1/chunks/*", at_replay))
        entities.append(replay.declare_subscriber("vtt/r1/**", at_replay))
        chunks = actor.declare_publisher("vtt/r1/chunks/a0",
                                         congestion_control=zenoh.CongestionControl.BLOCK,
                                         reliability=zenoh.Reliability.RELIABLE)
        entities.append(chunks)
        _until_delivered(chunks, "vtt/r1/chunks/a0", at_replay)
        for key in ("vtt/r1/weights/announce", "vtt/r1/acks/a1", "vtt/r1/alive/learner/x",
                    "vtt/r1/control/status/replay/replay", "other/key"):
            actor.put(key, b"denied")
        stranger.put("vtt/r1/chunks/a0", b"stranger")  # valid CA, CN of no subject
        chunks.put(b"marker")
        assert at_replay.wait_for("vtt/r1/chunks/a0", b"marker")
        learner.put("vtt/r1/weights/announce", b"from-learner")  # a service: allowed
        assert at_replay.wait_for("vtt/r1/weights/announce", b"from-learner")
        time.sleep(0.5)
        got = at_replay.items
        assert not [kp for kp in got if kp[1] in (b"denied", b"stranger")], got

        # services -> actor: acks and announcements arrive; other actors' chunks do not
        at_actor = Inbox()
        entities.append(actor_sub.declare_subscriber("vtt/r1/acks/a0", at_actor))
        entities.append(actor_sub.declare_subscriber("vtt/r1/weights/announce", at_actor))
        entities.append(actor_sub.declare_subscriber("vtt/r1/chunks/*", at_actor))  # denied
        _until_delivered(replay, "vtt/r1/acks/a0", at_actor)
        replay.put("vtt/r1/chunks/a1", b"denied")
        learner.put("vtt/r1/weights/announce", b"marker")
        assert at_actor.wait_for("vtt/r1/weights/announce", b"marker")
        time.sleep(0.5)
        assert "vtt/r1/chunks/a1" not in at_actor.received(), at_actor.items

        # queries: an actor gets the latest weights, but may not sample batches
        def answer(query):
            query.reply(str(query.key_expr), b"reply:" + str(query.key_expr).encode())

        entities.append(learner.declare_queryable("vtt/r1/weights", answer))
        entities.append(learner.declare_queryable("vtt/r1/sample", answer))

        def ask(session, key):
            return [r.ok.payload.to_bytes() for r in session.get(key, timeout=2.0)
                    if r.ok is not None]

        deadline = time.monotonic() + 10
        while not ask(replay, "vtt/r1/sample") and time.monotonic() < deadline:
            time.sleep(0.2)  # the queryables propagate
        assert ask(replay, "vtt/r1/sample") == [b"reply:vtt/r1/sample"]
        assert ask(actor, "vtt/r1/weights") == [b"reply:vtt/r1/weights"]
        assert ask(actor, "vtt/r1/sample") == []
    finally:
        for e in entities:
            e.undeclare()
        for s in sessions.values():
            s.close()
