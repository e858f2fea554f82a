"""A `vtt up` supervisor that dies (SIGKILL, the OOM killer) takes its role processes with
it: each gets SIGTERM (`services.launch.lifeline`), so none keeps running orphaned, holding the run
folder and the replay's data in the way of `vtt up --resume`. A real role (`vtt router`)
started by the real `Child`, in a supervisor process that the test kills."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from services.launch import lifeline
from tests.conftest import free_port, terminate

REPO = Path(__file__).resolve().parents[3]

SUPERVISOR = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from services.launch.children import Child
    port, log = sys.argv[1], Path(sys.argv[2])
    role = Child("router", "router", [sys.executable, "-m", "services.cli", "router",
                 "--listen", f"tcp/127.0.0.1:{port}", "--log", "error"], log)
    role.start()
    assert role.ready.wait(120), log.read_text()
    print(role.pid, flush=True)
    time.sleep(300)
""")


def _alive(pid: int) -> bool:
    """Running: an exited process not yet reaped (a zombie) counts as gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


def test_the_roles_stop_when_the_supervisor_is_killed(tmp_path):
    sup = subprocess.Popen([sys.executable, "-c", SUPERVISOR, str(free_port()),
                            str(tmp_path / "router.log")], stdout=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
    role = None
    try:
        role = int(sup.stdout.readline())  # once the router said it is up
        assert _alive(role)
        sup.send_signal(signal.SIGKILL)
        sup.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _alive(role) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(role), "the router outlived its killed supervisor"
    finally:
        terminate(sup)
        if role is not None and _alive(role):
            os.kill(role, signal.SIGKILL)


def test_a_process_without_a_supervisor_follows_none(monkeypatch):
    monkeypatch.delenv(lifeline.SUPERVISOR_PID, raising=False)
    assert lifeline.follow_supervisor() is False
    env = lifeline.supervised_env({"A": "1"})
    assert env == {"A": "1", lifeline.SUPERVISOR_PID: str(os.getpid())}
