"""Faults of the whole system, with the services as separate OS processes on loopback:
the Zenoh router every client goes through killed and restarted under a running run, by
hand (the test cluster) and by `vtt up` itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.launch.cluster import Cluster
from services.replay.client import ReplayClient
from services.transport import ZenohConfig, open_session
from tests.conftest import free_port

pytestmark = pytest.mark.slow
CLUSTER_RUN = "faults"
ROOT = Path(__file__).resolve().parents[2]
LEARNER = ["--min-steps", "100", "--pretrain", "2", "--steps", "100000000", "--publish-every",
           "2", "--eval-every", "0", "--checkpoint-every", "50", "--prefetch", "1"]
ACTOR = ["--max-episode-steps", "40", "--chunk-steps", "8", "--resend-after", "1",
         "--outbox", "8", "--drain", "90", "--json"]


def inserted(cluster: Cluster) -> float:
    return cluster.total(cluster.scrape("replay"), "vtt_replay_steps_inserted_total")


def received(cluster: Cluster, actor: str) -> float:
    return cluster.total(cluster.scrape(actor), "vtt_actor_weights_received_total")


def test_router_kill9_twice_every_client_reconnects_and_nothing_is_lost(cluster, tmp_path):
    steps = 800
    cluster.start_replay("--capacity-steps", "20000", data_dir=str(tmp_path / "replay"))
    cluster.start_learner(*LEARNER)
    actors = ("f0", "f1")
    for i, a in enumerate(actors):
        cluster.start_actor(a, *ACTOR, "--max-steps", str(steps), "--seed", str(i))
    cluster.wait_for(lambda: all(received(cluster, a) >= 1 for a in actors), 240,
                     "weights at both actors")
    recoveries = []
    for _ in range(2):
        cluster.kill("router")
        time.sleep(3.0)  # the clients lose the router: actors stall on their outboxes
        before = inserted(cluster)  # what got through before the kill, counted
        cluster.start_router()
        t0 = time.monotonic()
        cluster.wait_for(lambda b=before: inserted(cluster) > b, 60,
                         "chunks reaching the replay through the new router", every=0.1)
        recoveries.append(time.monotonic() - t0)
    # weights published after the restarts reach every actor
    got = {a: received(cluster, a) for a in actors}
    cluster.wait_for(lambda: all(received(cluster, a) > got[a] for a in actors), 120,
                     "new weight versions at both actors after the restarts")
    for a in actors:
        assert cluster.procs[a].wait(timeout=240) == 0, cluster.log_tail(a)
    assert cluster.alive("replay") and cluster.alive("learner"), "no service may exit"
    summaries = [json.loads((tmp_path / f"{a}.log").read_text().strip().splitlines()[-1])
                 for a in actors]
    assert all(s["outbox"] == 0 and s["env_steps"] == steps for s in summaries), summaries
    session = open_session(ZenohConfig(mode="client", connect=[cluster.endpoint]))
    try:
        status = ReplayClient(session, CLUSTER_RUN).status(timeout=10)
    finally:
        session.close()
    assert status["steps"] == len(actors) * steps, status  # none lost, none stored twice
    print(f"router kill -9 x2: recovery {', '.join(f'{r:.1f}' for r in recoveries)} s after "
          f"the new router started; {status['steps']} of {len(actors) * steps} steps stored, "
          f"resends {sum(s['resends'] for s in summaries)}")


def test_vtt_up_restarts_its_router_and_the_run_goes_on(tmp_path):
    folder = tmp_path / "up"
    up = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--task", "reach", "--preset", "tiny",
         "--actors", "1", "--min-steps", "100", "--pretrain", "2", "--eval-every", "0",
         "--updates-per-step", "0.05",
         "--progress-every", "1", "--run-dir", str(folder), "--router-port", str(free_port())],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        launch = _wait_json(folder / "up.json", lambda d: "summary" in d
                            and d["summary"].get("env_steps", 0) > 150, 240, up)
        router_pid = _pid_of("router", launch["endpoint"])
        steps = launch["summary"]["env_steps"]
        os.kill(router_pid, signal.SIGKILL)
        after = _wait_json(folder / "up.json", lambda d: d["summary"].get("router_restarts", 0)
                           >= 1 and d["summary"]["env_steps"] > steps + 100, 180, up)
        assert after["summary"]["failure"] is None
        assert _pid_of("router", launch["endpoint"]) != router_pid
    finally:
        up.send_signal(signal.SIGTERM)
        out, err = up.communicate(timeout=120)
    assert up.returncode == 0, err[-3000:]
    assert "restarting it on" in err
    final = json.loads((folder / "up.json").read_text())["summary"]
    assert final["router_restarts"] == 1 and all(v == 0 for v in final["exit"].values()), final


def _wait_json(path: Path, predicate, timeout: float, proc) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        try:
            data = json.loads(path.read_text())
            if predicate(data):
                return data
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.5)
    raise TimeoutError(f"{path} never met the condition")


def _pid_of(role: str, endpoint: str) -> int:
    """The pid of the `vtt <role>` process listening on `endpoint`."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if role.encode() in cmd and endpoint.encode() in cmd:
            return int(proc.name)
    raise LookupError(f"no {role} process on {endpoint}")
