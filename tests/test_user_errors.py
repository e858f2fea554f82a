"""Bad input gets one line, `vtt <command>: error: ...`, and exit status 2; `--debug` shows the
traceback instead.

Each case is the real command in this process (real Zenoh sessions, real sockets, real files):
a flag of the wrong type, a bad `--set`, a run folder that does not exist or cannot be
written, an endpoint nothing listens on, a port in use, a missing config file, a file that is
not a checkpoint. The router's own cases are in tests/deploy/test_router.py (a subprocess each:
its log setup is once per process).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from services.cli import main
from services.errors import UserError
from services.launch.up import UpConfig
from tests.conftest import error_lines, free_port, user_error
from vtt.guard import save_calibration
from vtt.learning.checkpoint import save_checkpoint

REPO = Path(__file__).resolve().parents[1]

# (argv, words the error line must hold); {busy}: a port something listens on, {closed}: a
# port nothing listens on, {tmp}: this test's folder, {held}: a folder with a learner
# checkpoint, {junk}: a file that is not a checkpoint, {toml}: a file that is not TOML,
# {upheld}: a stopped `vtt up` run of the default flags (its up.json), {guard}: a guard
# calibration file.
CASES = [
    (["local", "--set", "sac.batch_size=abc"], "config field sac.batch_size takes int, got 'abc'"),
    (["local", "--set", "sac.nope=1"], "unknown config field sac.nope; known: batch_size"),
    (["local", "--set", "sac=3"], "config field sac is a section"),
    (["local", "--set", "nonsense"], "--set 'nonsense' must look like section.field=value"),
    (["local", "--env-set", "foo=1"], "unknown reach option 'foo'"),
    (["local", "--resume", "--run-dir", "{tmp}/none"], "holds no run"),
    (["local", "--resume", "--run-dir", "{held}"], "holds a vtt learner run, not a vtt local one"),
    (["local", "--run-dir", "/proc/vtt-no-such/run"],
     "--run-dir /proc/vtt-no-such/run: cannot create it"),
    (["local", "--minutes", "-1"], "argument --minutes: must be > 0, got -1"),
    (["local", "--steps", "abc"], "argument --steps: takes int, got 'abc'"),
    (["local", "--steps", "10"], "argument --steps: must be >= 100, got 10"),
    (["local", "--num-envs", "0"], "argument --num-envs: must be > 0, got 0"),
    (["local", "--metrics-port", "99999"], "argument --metrics-port: must be a TCP port"),
    (["local", "--metrics-port", "{busy}", "--run-dir", "{tmp}/m"], "Address already in use"),
    (["replay"], "give --task or --action-dim"),
    (["replay", "--task", "reach", "--listen", "garbage"],
     "--listen ['garbage']: Endpoints must be of the form <protocol>/<address>"),
    (["replay", "--task", "reach", "--listen", "tcp/127.0.0.1:{busy}"],
     "cannot open a Zenoh session (mode=peer listen=['tcp/127.0.0.1:{busy}']): Can not create"),
    (["replay", "--task", "reach", "--run", "bad!id"], "argument --run: must be 1..64 chars"),
    (["replay", "--task", "reach", "--zenoh-config", "{tmp}/missing.json5"],
     "zenoh config {tmp}/missing.json5: No such file"),
    (["replay", "--task", "reach", "--data-dir", "/proc/vtt-no-such"],
     "--data-dir /proc/vtt-no-such: cannot create it"),
    (["replay", "--task", "reach", "--metrics-port", "{busy}"],
     "--metrics-port {busy} on 127.0.0.1: Address already in use"),
    (["learner", "--connect", "tcp/127.0.0.1:{closed}", "--run-dir", "{tmp}/l"],
     "mode=client connect=['tcp/127.0.0.1:{closed}']): Unable to connect"),
    (["learner", "--resume", "--run-dir", "{tmp}/none"], "holds no learner checkpoint"),
    (["learner", "--resume"], "--resume needs --run-dir"),
    (["learner", "--run-dir", "{held}"],
     "already holds a learner run (checkpoints/latest.pt): pass --resume"),
    (["learner", "--run-dir", "/proc/vtt-no-such"],
     "--run-dir /proc/vtt-no-such: cannot create it"),
    (["learner", "--set", "alignment_loss=1", "--run-dir", "{tmp}/l"],
     "config field alignment_loss takes bool, got 1"),
    (["learner", "--prefetch", "0"], "argument --prefetch: must be > 0"),
    (["actor", "--connect", "tcp/127.0.0.1:{closed}"], "Unable to connect"),
    (["actor", "--env", "robot"], "--env robot needs --robot-config"),
    (["actor", "--env", "robot", "--robot-config", "{tmp}/missing.json"], "does not exist"),
    (["actor", "--actor-id", "a/b"], "argument --actor-id: must be 1..64 chars"),
    (["actor", "--set", "sac.nope=1"], "unknown config field sac.nope"),
    (["actor", "--guard", "{tmp}/missing.json"], "guard calibration file '{tmp}/missing.json' "
                                                 "does not exist"),
    (["actor", "--guard", "{junk}"], "is not readable JSON"),
    (["actor", "--fusion", "concat", "--guard", "{guard}"],
     "the guard needs an alignment head: fusion 'concat' has none"),
    (["fake-robot", "--fault", "blurry"], "unknown fault 'blurry'; known: frozen"),
    (["guard", "calibrate", "--checkpoint", "{junk}"], "cannot read the checkpoint {junk}"),
    (["guard", "calibrate", "--checkpoint", "{held}", "--k", "0"], "argument --k: must be > 0"),
    (["guard", "calibrate", "--checkpoint", "{held}", "--frozen-k", "-1"],
     "frozen_k must be an integer >= 0"),
    (["bench", "guard", "--checkpoint", "{junk}", "--faults", "blurry"], "unknown fault 'blurry'"),
    (["eval", "{junk}"], "cannot read the checkpoint {junk}"),
    (["eval", "{tmp}/missing.pt"], "no checkpoint file or run folder at {tmp}/missing.pt"),
    (["eval", "{held}", "--episodes", "0"], "argument --episodes: must be > 0"),
    (["experiment", "{toml}"], "not valid TOML"),
    (["experiment", "{tmp}/missing.toml"], "no spec file"),
    (["fake-robot", "--config", "{tmp}/missing.json"], "does not exist"),
    (["fake-robot", "--listen", "tcp/127.0.0.1:{busy}"], "Address already in use"),
    (["fake-robot", "--wrench-offset", "1,2,x"], "--wrench-offset needs 6 comma-separated numbers"),
    (["viz", "curves", "{tmp}/none", "--out", "{tmp}/x.png"], "no evaluations"),
    (["envs", "check", "--tasks", "juggling"], "juggling"),
    (["up", "--resume"], "--resume needs --run-dir (the folder holding up.json)"),
    (["up", "--resume", "--run-dir", "{tmp}/none"], "holds no vtt up run (no up.json)"),
    (["up", "--run-dir", "{upheld}"], "already holds a run: pass --resume to continue it"),
    (["up", "--resume", "--run-dir", "{upheld}", "--task", "pushing", "--fusion", "concat"],
     "was started with task='reach' (now 'pushing'), fusion='vtt' (now 'concat')"),
    # a live supervisor's running summary (what it rewrites as it goes) is not a finished run
    (["up", "--resume", "--run-dir", "{uplive}"], "is still running (vtt up pid"),
    (["up", "--resume", "--run-dir", "{upheld}", "--minutes", "1"],
     "has already run 2.0 min of its --minutes 1: give a larger budget"),
    (["dataset", "export", "{tmp}/none", "{tmp}/out"], "neither a demonstration set "
                                                       "(manifest.json) nor a replay log"),
    (["dataset", "export", "{tmp}", "{tmp}/out", "--fps", "0"], "argument --fps: must be > 0"),
    (["local", "--task", "reach", "--demos", "{tmp}/none"], "--demos {tmp}/none: no "
                                                            "demonstration set"),
    ([], "the following arguments are required: COMMAND"),
]


@pytest.fixture
def places(tmp_path):
    """The fill-ins of CASES: a busy port (kept listening), a closed one, files and folders."""
    held = tmp_path / "held"
    save_checkpoint(held / "checkpoints",
                    {"agent": {}, "counters": {"learner_step": 1}, "config": {}})
    (held / "config.json").write_text('{"learner": {}, "agent": {}}')
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    save_calibration(tmp_path / "guard.json", {"threshold": 0.6, "k": 5, "window": 5})
    (tmp_path / "bad.toml").write_text("tasks = [[[\n")
    upheld = tmp_path / "upheld"
    upheld.mkdir()
    (upheld / "up.json").write_text(json.dumps(
        {"config": asdict(UpConfig()), "summary": {"wall_s": 120.0, "env_steps": 500}}))
    uplive = tmp_path / "uplive"
    uplive.mkdir()
    # a process whose command line reads as a `vtt up` supervisor's
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)",
                             "services.cli", "up"])
    (uplive / "up.json").write_text(json.dumps(
        {"config": asdict(UpConfig()), "pid": live.pid,
         "summary": {"wall_s": 5.0, "env_steps": 50, "running": True}}))
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        yield {"busy": busy.getsockname()[1], "closed": free_port(), "tmp": tmp_path,
               "held": held, "upheld": upheld, "uplive": uplive, "junk": tmp_path / "junk.pt",
               "guard": tmp_path / "guard.json", "toml": tmp_path / "bad.toml"}
    for sig, handler in handlers.items():  # commands install their stop handlers
        signal.signal(sig, handler)
    live.kill()
    live.wait()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("argv, words", CASES, ids=[" ".join(a) or "(none)" for a, _ in CASES])
def test_bad_input_is_one_line(argv, words, places, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # run folders a case might create land here
    argv = [a.format(**places) for a in argv]
    line = user_error(capsys, argv)
    assert words.format(**places) in line, line
    assert "Traceback" not in line and ".rs:" not in line


def test_debug_shows_the_traceback(places, capsys):
    argv = ["learner", "--set", "sac.batch_size=abc", "--run-dir", str(places["tmp"] / "l")]
    for flagged in (["--debug", *argv], [*argv, "--debug"]):
        with pytest.raises(UserError, match="sac.batch_size takes int"):
            main(flagged)


def test_the_console_script_exits_2_with_one_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    argv = [sys.executable, "-m", "services.cli", "learner", "--set", "sac.batch_size=abc",
            "--run-dir", str(tmp_path / "l")]
    quiet = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
    assert quiet.returncode == 2, quiet.stderr
    assert error_lines(quiet.stderr) == [
        "vtt learner: error: --set: config field sac.batch_size takes int, got 'abc'"]
    loud = subprocess.run([*argv, "--debug"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert loud.returncode == 1 and "Traceback" in loud.stderr
    assert "services.errors.UserError: --set: config field sac.batch_size" in loud.stderr
