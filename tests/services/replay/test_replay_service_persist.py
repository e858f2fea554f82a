"""Persistence: kill -9 the replay PROCESS mid-ingest, tear the log's tail, restart it;
every acked chunk is still there (re-sent, each is acked as a duplicate) and the torn tail
is skipped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from replay_probe import Probe

from services.replay.client import ReplayClient, ReplayUnavailable
from services.replay.synthetic import ChunkMaker
from services.transport import ZenohConfig, open_session

RUN = "t1"
ROOT = Path(__file__).resolve().parents[3]


def start_replay(connect_port: int, data_dir: Path, log_path: Path) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "services.replay",
        "--run",
        RUN,
        "--connect",
        f"tcp/127.0.0.1:{connect_port}",
        "--capacity-steps",
        "4000",
        "--task",
        "reach",
        "--data-dir",
        str(data_dir),
        "--segment-mb",
        "0.25",
        "--sample-threads",
        "1",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=open(log_path, "wb")
    )


def wait_status(client: ReplayClient, timeout: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return client.status(timeout=1.0)
        except ReplayUnavailable:
            time.sleep(0.1)
    raise AssertionError("replay process did not come up")


def test_acked_chunks_survive_kill9_and_torn_tail(tmp_path, port):
    session = open_session(ZenohConfig.loopback_listener(port))
    probe = Probe(session, "a1", RUN)
    client = ReplayClient(session, RUN, slack_s=5.0)
    data_dir = tmp_path / "replay"
    proc = start_replay(port, data_dir, tmp_path / "first.log")
    try:
        wait_status(client)
        mk = ChunkMaker(RUN, "a1", chunk_steps=5, episode_steps=20)
        sent = []
        stop = threading.Event()

        def publish():
            for c in mk.stream():
                if stop.is_set():
                    return
                sent.append(c)
                probe.send(c)
                time.sleep(0.002)

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        deadline = time.monotonic() + 30
        while sum(a.status == "stored" for a in probe.acks) < 60 and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)  # mid-ingest: the publisher is still sending
        proc.wait(10)
        stop.set()
        t.join(5)
        acked = {a.chunk_seq for a in probe.acks if a.status == "stored"}
        assert len(acked) >= 60

        # a torn write: the first half of a record appended after the last complete one
        last = sorted(data_dir.glob("seg-*.log"))[-1]
        data = last.read_bytes()
        with open(last, "ab") as f:
            f.write(data[: len(data) // 2][-9000:] if len(data) > 9000 else data[:7])
            f.write(b"VTR1\xff\xff\x00\x00garbage")

        proc = start_replay(port, data_dir, tmp_path / "second.log")
        status = wait_status(client)
        assert status["chunks_reloaded"] >= len(acked)
        by_seq = {c.chunk_seq: c for c in sent}
        probe.acks.clear()
        for seq in sorted(acked):  # the actor's outbox resends: all must be duplicates
            probe.send(by_seq[seq])
        for seq in sorted(acked):
            ack = probe.wait_ack(seq, timeout=10)
            assert ack is not None and ack.status == "duplicate", (seq, ack)
        # and the service goes on: new chunks stored, batches served
        fresh = ChunkMaker(RUN, "a2", chunk_steps=10, episode_steps=10).episode_chunks()[0]
        probe2 = Probe(session, "a2", RUN)
        assert probe2.send_until_acked(fresh).status == "stored"
        assert client.sample("model", 4, timeout=2.0)["rgb"].shape == (4, 9, 3, 84, 84)
        log_text = (tmp_path / "second.log").read_text()
        assert "torn tail" in log_text or "skipping" in log_text
        probe2.close()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        probe.close()
        session.close()
