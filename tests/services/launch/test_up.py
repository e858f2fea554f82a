"""`vtt up`: real processes (router, replay, learner, two actors) on this host.

The launcher trains (the learner's updates and weight versions rise, both actors step), an
actor killed with SIGKILL is restarted and its steps still count, SIGTERM stops everything in
order with exit status 0, and the last stdout line is the JSON summary. `vtt up --resume`
then continues that run with one actor: the learner from its checkpoint, the replay from its
data, no random steps owed, every segment's steps counted.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.progress import parse_line
from tests.conftest import free_port, terminate

REPO = Path(__file__).resolve().parents[3]


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))


def _run_up(argv: list[str], cwd: Path, done) -> tuple[int, str, dict]:
    """Run `vtt up argv` until `done(line)` is true for one of its stderr lines (it may act on
    the run: kill a process, ask for its status), then SIGTERM it; its exit status, its
    stderr and its summary (the last stdout line)."""
    argv = [sys.executable, "-m", "services.cli", "up", *argv]
    proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    err: queue.Queue = queue.Queue()
    reader = threading.Thread(target=_lines, args=(proc.stderr, err), daemon=True)
    reader.start()
    seen: list[str] = []
    finished = False
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and not finished:
            try:
                line = err.get(timeout=5)
            except queue.Empty:
                assert proc.poll() is None, "\n".join(seen[-20:])
                continue
            seen.append(line)
            finished = done(line)
        assert finished, "\n".join(seen[-30:])
        proc.send_signal(signal.SIGTERM)
        out = proc.stdout.read()  # until the launcher exits (it stops its processes first)
        proc.wait(timeout=180)
        reader.join(timeout=30)
    finally:
        terminate(proc)
    while not err.empty():
        seen.append(err.get())
    return proc.returncode, "\n".join(seen), json.loads(out.strip().splitlines()[-1])


def test_vtt_up_trains_restarts_a_killed_actor_and_stops_cleanly(tmp_path):
    router_port = free_port()
    # the smoke pacing: the learning recipe's 0.5 iterations per env step would hold the cpu
    # preset's actors at the learner's pace, and this test is about processes, not learning
    argv = ["--actors", "2", "--minutes", "6", "--min-steps", "60", "--pretrain", "3",
            "--updates-per-step", "0.05",
            "--eval-every", "100000", "--progress-every", "3", "--router-port",
            str(router_port), "--runs", str(tmp_path), "--stop-timeout", "60"]
    pids: dict[str, int] = {}
    seen = {"killed": False, "restarted": False, "a1_before": 0}
    status: dict = {}

    def done(line: str) -> bool:
        started = re.search(r"\] (a\d|router|replay|learner) (?:re)?started \(pid (\d+)", line)
        if started:
            pids[started.group(1)] = int(started.group(2))
            seen["restarted"] |= seen["killed"] and "restarted" in line
        m = re.search(r"\] up \| learner \S+ updates (\d+) v(\d+)", line)
        a1 = re.search(r"\ba1 (\d+)", line)
        if m and int(m.group(1)) > 0 and not seen["killed"]:
            os.kill(pids["a1"], signal.SIGKILL)
            seen["killed"], seen["a1_before"] = True, int(a1.group(1))
        # the restarted a1 has stepped: its new run's steps add to the killed run's
        if (m and seen["restarted"] and a1 and int(a1.group(1)) > seen["a1_before"]
                and "actors 2/2" in line):
            # the killed a1's last progress line can land after the up line that set
            # a1_before, so the new a1 may not have answered yet, and a role busy loading
            # torch on a loaded machine may answer after the query's timeout: ask until
            # every role has answered
            deadline = time.monotonic() + 90
            while True:
                status.update(_status(router_port, tmp_path))
                if set(status["json"]["roles"]) == EVERY_ROLE or time.monotonic() > deadline:
                    return True
                time.sleep(1)
        return False

    code, text, summary = _run_up(argv, tmp_path, done)
    assert code == 0, text[-3000:]
    assert re.search(r"a1 exited with signal SIGKILL after \d+ s .*; restart in 1 s", text), text
    assert re.search(r"stopped: learner status 0, a0 status 0, a1 status 0, replay status 0, "
                     r"router status 0", text), text
    assert summary["failure"] is None
    assert summary["actors"]["a1"]["restarts"] == 1 and summary["actors"]["a0"]["restarts"] == 0
    assert all(a["env_steps"] > 0 for a in summary["actors"].values()), summary
    assert summary["env_steps"] == sum(a["env_steps"] for a in summary["actors"].values())
    learner = summary["learner"]
    assert learner["updates"] > 0 and learner["weights_version"] >= 1, learner
    folder = Path(summary["run_dir"])
    assert (folder / "learner" / "checkpoints" / "latest.pt").exists()
    assert (folder / "command.toml").exists() and (folder / "learner" / "command.toml").exists()
    assert {p.name for p in folder.glob("*.log")} == {
        "router.log", "replay.log", "learner.log", "actor-a0.log", "actor-a1.log"}
    assert "start 2:" in (folder / "actor-a1.log").read_text()  # the restart's command line
    assert json.loads((folder / "up.json").read_text())["summary"] == summary
    # `vtt status` during the run: every role answered with its counters
    roles = status["json"]["roles"]
    assert set(roles) == EVERY_ROLE, roles
    assert status["json"]["actors_alive"] == ["a0", "a1"]
    assert roles["learner/learner"]["phase"] in ("pretrain", "slac")
    assert roles["learner/learner"]["updates"] > 0 and roles["replay/replay"]["steps"] > 0
    assert roles["actor/a1"]["env_steps"] > 0 and "policy_version" in roles["actor/a0"]
    text = status["text"]
    assert "run up" in text and "learner: phase " in text and "actors: 2 alive (a0, a1)" in text
    assert re.search(r"replay replay: [\d,]+ steps", text), text
    _resume(folder, summary, router_port)


def _resume(folder: Path, first: dict, router_port: int) -> None:
    """`vtt up --resume` of the stopped run with one actor, until the learner trains past the
    first segment's updates; then SIGTERM."""
    argv = ["--resume", "--run-dir", str(folder), "--actors", "1", "--minutes", "12",
            "--min-steps", "60", "--pretrain", "3", "--eval-every", "100000",
            "--updates-per-step", "0.05",
            "--progress-every", "3", "--router-port", str(router_port), "--stop-timeout", "60"]
    first_updates = first["learner"]["updates"]
    snapshot: dict = {}

    def done(line: str) -> bool:
        m = re.search(r"\] up \| learner \S+ updates (\d+) v\d+.*\ba0 (\d+)", line)
        if not (m and int(m.group(1)) > first_updates
                and int(m.group(2)) > first["actors"]["a0"]["env_steps"]):
            return False
        # what a kill -9 of the supervisor would leave: this segment's counts so far
        snapshot.update(json.loads((folder / "up.json").read_text()).get("summary", {}))
        return snapshot.get("running", False) and (
            snapshot["actors"]["a0"]["env_steps"] > first["actors"]["a0"]["env_steps"])

    code, text, summary = _run_up(argv, folder.parent, done)
    assert code == 0, text[-3000:]
    assert re.search(r"resuming .*: segment 2, \d+ s and \d+ env steps before; 0 random "
                     r"steps per actor", text), text
    assert summary["failure"] is None and summary["segment"] == 2
    assert summary["run_wall_s"] > summary["wall_s"] >= 0
    # a0's steps continue from the first segment's; a1 (not run now) keeps its count
    assert summary["actors"]["a0"]["env_steps"] > first["actors"]["a0"]["env_steps"]
    assert summary["actors"]["a1"] == first["actors"]["a1"]
    assert summary["learner"]["updates"] > first_updates, summary["learner"]
    launch = json.loads((folder / "up.json").read_text())
    assert launch["segments"] == [first] and launch["summary"] == summary
    assert "--resume-if-any" in launch["argv"]["learner"]
    assert snapshot["segment"] == 2 and snapshot["env_steps"] > first["env_steps"]
    assert "running" not in summary
    assert launch["argv"]["a0"][launch["argv"]["a0"].index("--random-steps") + 1] == "0"
    learner_log = (folder / "learner.log").read_text()
    assert re.search(r"learner ready .*resume=True", learner_log), learner_log[-2000:]


EVERY_ROLE = {"replay/replay", "learner/learner", "actor/a0", "actor/a1"}


def _status(router_port: int, cwd: Path) -> dict:
    """`vtt status` of the live run, as JSON and as text (real processes, real router)."""
    argv = [sys.executable, "-m", "services.cli", "status", "--run", "up", "--connect",
            f"tcp/127.0.0.1:{router_port}", "--timeout", "10"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    as_json = subprocess.run([*argv, "--json"], cwd=cwd, env=env, capture_output=True,
                             text=True, timeout=120)
    assert as_json.returncode == 0, as_json.stderr
    as_text = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                             timeout=120)
    assert as_text.returncode == 0, as_text.stderr
    return {"json": json.loads(as_json.stdout.strip().splitlines()[-1]), "text": as_text.stdout}


def test_progress_lines_read_back():
    """parse_line on the three roles' lines as printed by a real `vtt up` run (its logs)."""
    learner = parse_line("[    29s] learner | slac     | env_steps     234 | updates      5 | v1 "
                         "| eval success 0.20 return -3.1 | model -1.2e+04 | critic 1.0")
    assert learner["role"] == "learner" and learner["phase"] == "slac"
    assert learner["fields"]["updates"] == "5" and learner["fields"]["version"] == "v1"
    assert learner["fields"]["eval success"] == "0.20"
    actor = parse_line("[    12s] actor a0 | steps     326 ( 32.6/s) | episodes 6 | v0 (lag 0) "
                       "| outbox 12 | acked 8")
    assert actor["id"] == "a0" and actor["fields"]["steps"] == "326"
    assert actor["fields"]["version"] == "v0"
    replay = parse_line("[    12s] replay replay | steps     234 (inserted 250,  20.1/s) | "
                        "episodes 4 | actors 2 | batches 3 | limiter 0 samples / 234 inserts")
    assert replay["fields"]["steps"] == "234" and replay["fields"]["actors"] == "2"
    assert parse_line("vtt router: up zid=abc") is None
