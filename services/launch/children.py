"""One process a supervisor started (`Child`): its command line, its log file, its last
progress line and summary line, its stop; the one stop order (`stop_in_order`); and how an
exit status reads. `vtt up` (`services/launch/up.py`), the loopback cluster of the benches
and the multi-process tests (`services/launch/cluster.py`) and the experiment runner
(`services/experiment/grid.py`) start and stop their processes through these."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

from services.launch.lifeline import supervised_env
from services.progress import parse_line

log = logging.getLogger("vtt.up")

# the line each role prints once it serves
READY = {"router": "vtt router: up", "replay": "replay ready", "learner": "learner ready",
         "actor": "actor ready"}


class Child:
    """One `vtt <role>` process: its log file, its last progress line, its summary line.

    Every child runs in a session of its own (a Ctrl-C on the terminal reaches the
    supervisor only, which stops the children in order). `watch` (vtt up): its stdout and
    stderr come through pipes, each line into the log and parsed (ready, progress and summary
    lines); without it (the cluster, the experiment runner, which parse nothing) both go
    straight to the log file. `env`: variables over this process's environment. `lifeline`:
    the child stops when this process dies (`services.launch.lifeline`)."""

    def __init__(self, name: str, role: str, argv: list[str], log_path: Path,
                 env: dict[str, str] | None = None, watch: bool = True, lifeline: bool = True):
        self.name, self.role, self.argv, self.log_path = name, role, argv, Path(log_path)
        self.env, self.watch, self.lifeline = dict(env or {}), watch, lifeline
        self.proc: subprocess.Popen | None = None
        self.ready = threading.Event()
        self.progress: dict | None = None  # the last progress line, parsed
        self.summaries: list[dict] = []  # the --json line of each run of the process
        self.last_line = ""
        self.started_at = 0.0
        self.runs = 0
        self.banked_steps = 0  # env steps of earlier runs that ended without a summary line
        self._summaries_before = 0  # summaries seen before the current run began
        self._readers: list[threading.Thread] = []
        self._lock = threading.Lock()

    def start(self, argv: list[str] | None = None) -> None:
        self.argv = argv or self.argv
        self.ready.clear()
        if self.runs and len(self.summaries) == self._summaries_before and self.progress:
            self.banked_steps += int(self.progress["fields"].get("steps", 0))  # killed run
        self._summaries_before = len(self.summaries)
        self.progress = None
        self.runs += 1
        self.started_at = time.monotonic()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        env = supervised_env(env) if self.lifeline else env
        with self.log_path.open("a") as f:
            f.write(f"# {time.strftime('%H:%M:%S')} start {self.runs}: {' '.join(self.argv)}\n")
        if not self.watch:  # the child writes its log itself
            with self.log_path.open("ab") as log_file:
                self.proc = subprocess.Popen(self.argv, stdout=log_file,
                                             stderr=subprocess.STDOUT, start_new_session=True,
                                             env=env)
            self._readers = []
            return
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1, start_new_session=True, env=env)
        self._readers = [threading.Thread(target=self._read, args=(stream, is_out), daemon=True,
                                          name=f"{self.name}-{'out' if is_out else 'err'}")
                         for stream, is_out in ((self.proc.stdout, True),
                                                (self.proc.stderr, False))]
        for t in self._readers:
            t.start()

    def _read(self, stream, is_stdout: bool) -> None:
        with self.log_path.open("a") as f:
            for line in stream:
                f.write(line)
                f.flush()
                line = line.rstrip("\n")
                if is_stdout and line.startswith("{"):
                    with contextlib.suppress(ValueError):  # a line that only looks like JSON
                        self.summaries.append(json.loads(line))
                    continue
                if line.strip():
                    self.last_line = line
                if line.startswith(READY[self.role]):
                    self.ready.set()
                parsed = parse_line(line)
                if parsed is not None:
                    with self._lock:
                        self.progress = parsed

    def env_steps(self) -> int:
        """Env steps of every run of this (actor) process: the summaries of the runs that
        printed one, the last progress line of those killed before they could, and the
        running one's last progress line."""
        steps = self.banked_steps + sum(int(s.get("env_steps", 0)) for s in self.summaries)
        if len(self.summaries) == self._summaries_before and self.progress is not None:
            steps += int(self.progress["fields"].get("steps", 0))
        return steps

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def drain(self) -> None:
        """Once the process has exited: let the readers write the rest of its output."""
        for t in self._readers:
            t.join(timeout=10)

    def wait(self, timeout: float) -> int | None:
        """The exit status, SIGKILL after `timeout` s; then the readers drain the pipes."""
        if self.proc is None:
            return None
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in %.0f s: killed", self.name, timeout)
            self.proc.kill()
            code = self.proc.wait()
        for t in self._readers:
            t.join(timeout=10)
        return code


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"status {code}"


def stop_in_order(groups: list[list[tuple[str, subprocess.Popen]]], timeout_s: float,
                  kill_now: Callable[[], bool] | None = None,
                  say: Callable[[str], None] | None = None) -> dict[str, int]:
    """The one stop order of every supervisor here (`vtt up`, the process harness, the
    experiment runner): group after group, SIGTERM every live member, wait up to `timeout_s`
    for the group, then SIGKILL what is left (at once when `kill_now()` turns true: a second
    Ctrl-C), each kill said through `say`. Returns {name: exit status}."""
    codes: dict[str, int] = {}
    for group in groups:
        for _, proc in group:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while any(proc.poll() is None for _, proc in group):
            again = kill_now is not None and kill_now()
            if again or time.monotonic() >= deadline:
                for name, proc in group:
                    if proc.poll() is None:
                        if say is not None:
                            say(f"killing {name} (pid {proc.pid}): "
                                + ("a second signal" if again
                                   else f"not stopped after {timeout_s:g}s"))
                        proc.kill()
                for _, proc in group:
                    proc.wait()
                break
            time.sleep(0.05)
        codes.update({name: proc.returncode for name, proc in group})
    return codes
