"""Separate `vtt` processes of one run on loopback: the harness of `vtt bench system`, the
GPU check and the multi-process tests.

`Cluster` starts a router, a replay, a learner and actors as OS processes routed over
127.0.0.1 (free ports, one log per process under its folder), kills and stops them in order,
and scrapes their /metrics endpoints. Each process is a `services.launch.children.Child`,
as `vtt up`'s are, and stops in `stop_in_order`'s order.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families

from services.launch.children import Child, stop_in_order
from services.launch.ports import free_port


class Cluster:
    """Separate OS processes of one run on loopback, routed by `vtt router`."""

    def __init__(self, workdir, run: str = "bench", task: str = "reach",
                 agent_args: list[str] | None = None):
        self.python = sys.executable
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.run = run
        self.task = task
        self.agent_args = list(agent_args or [])
        self.router_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.children: dict[str, Child] = {}  # the running ones
        self.metrics_ports: dict[str, int] = {}
        self.logs: dict[str, Path] = {}  # every process's log, the stopped ones' too

    @property
    def procs(self) -> dict[str, subprocess.Popen]:
        """The running processes by name."""
        return {name: child.proc for name, child in self.children.items()}

    # ------------------------------------------------------------------ processes
    def spawn(self, name: str, argv: list[str], metrics: bool = True) -> subprocess.Popen:
        if metrics:
            port = free_port()
            self.metrics_ports[name] = port
            argv = [*argv, "--metrics-port", str(port)]
        self.logs[name] = self.workdir / f"{name}.log"
        # no lifeline: a test may start a process from a thread that ends before it
        child = Child(name, name, argv, self.logs[name], env={"OMP_NUM_THREADS": "1"},
                      watch=False, lifeline=False)
        child.start()
        self.children[name] = child
        return child.proc

    def vtt(self, *args: str) -> list[str]:
        return [self.python, "-m", "services.cli", *args]

    def start_router(self):
        return self.spawn("router", self.vtt("router", "--listen", self.endpoint), metrics=False)

    def start_replay(self, *extra: str, data_dir: str | None = None, fsync: bool = False):
        argv = self.vtt("replay", "--run", self.run, "--mode", "client", "--connect",
                        self.endpoint, "--task", self.task, *([] if fsync else ["--no-fsync"]), *extra)
        if data_dir:
            argv += ["--data-dir", data_dir]
        return self.spawn("replay", argv)

    def start_learner(self, *extra: str, run_dir: str | None = None, resume: bool = False):
        argv = self.vtt("learner", "--run", self.run, "--connect", self.endpoint,
                        "--task", self.task, "--threads", "1",
                        "--run-dir", run_dir or str(self.workdir / "learner"), *self.agent_args,
                        *extra)
        if resume:
            argv.append("--resume")
        return self.spawn("learner", argv)

    def start_actor(self, actor_id: str, *extra: str):
        argv = self.vtt("actor", "--run", self.run, "--connect", self.endpoint,
                        "--task", self.task, "--actor-id", actor_id, *self.agent_args, *extra)
        return self.spawn(actor_id, argv)

    def kill(self, name: str, sig: int | None = None) -> int:
        proc = self.children.pop(name).proc
        proc.send_signal(signal.SIGKILL if sig is None else sig)
        try:
            return proc.wait(timeout=60)
        except subprocess.TimeoutExpired as exc:
            raise TimeoutError(f"{name} (pid {proc.pid}) still runs 60 s after the signal\n"
                               f"{self.log_tail(name)}\n--- its stacks\n"
                               f"{process_stacks(proc.pid)}") from exc

    def alive(self, name: str) -> bool:
        child = self.children.get(name)
        return child is not None and child.poll() is None

    def stop(self, timeout_s: float = 20.0) -> None:
        """SIGTERM everything, one group at a time: every actor at once (while the replay still
        acks), then the learner, the replay and the router; whatever a group leaves running
        after `timeout_s` is killed."""
        order = ["learner", "replay", "router"]
        procs = self.procs
        groups = [[n for n in procs if n not in order]] + [[n] for n in order]
        stop_in_order([[(n, procs[n]) for n in g if n in procs] for g in groups], timeout_s)
        self.children.clear()

    def log_tail(self, name: str, chars: int = 3000) -> str:
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    # ------------------------------------------------------------------ metrics
    def scrape(self, name: str, timeout: float = 2.0) -> dict[str, float]:
        """{'metric{label="v",...}': value} from a process's /metrics; {} if unreachable."""
        port = self.metrics_ports.get(name)
        return {} if port is None else scrape_port(port, timeout)

    @staticmethod
    def total(metrics: dict[str, float], name: str) -> float:
        """Sum of a metric over all its label sets; 0 for an empty scrape (the process was
        unreachable). A metric that a non-empty scrape lacks raises KeyError (a renamed metric
        must not read 0)."""
        values = [v for k, v in metrics.items() if k == name or k.startswith(name + "{")]
        if not values and metrics:
            raise KeyError(f"metric {name!r} is not in the scrape")
        return sum(values)

    def wait_for(self, predicate, timeout: float, what: str, every: float = 0.5):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"while waiting for {what}: {dead} exited\n"
                                   + "\n".join(f"--- {n}\n{self.log_tail(n)}" for n in dead))
            time.sleep(every)
        raise TimeoutError(f"timed out after {timeout}s waiting for {what}\n" + "\n".join(
            f"--- {n}\n{self.log_tail(n, 1500)}" for n in self.logs) + "".join(
            f"\n--- {n}'s stacks\n{process_stacks(p.pid)}" for n, p in self.procs.items()
            if p.poll() is None))


def process_stacks(pid: int) -> str:
    """Every thread's Python and native stack of a running process (py-spy, a dev
    dependency), for the message of a test that waited on it in vain; one line saying why
    not where py-spy is missing or may not attach."""
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        text = "(no py-spy on PATH: no Python stacks)"
    else:
        try:
            r = subprocess.run([spy, "dump", "--native", "--pid", str(pid)],
                               capture_output=True, text=True, timeout=60)
            text = (r.stdout + r.stderr).strip()
        except (OSError, subprocess.TimeoutExpired) as exc:
            text = f"(py-spy failed: {exc})"
    return text + "\n" + kernel_threads(pid)


def kernel_threads(pid: int) -> str:
    """Each thread's name, state and where it waits in the kernel (/proc; the kernel stack
    where readable): what a process that no longer runs Python code is stuck on."""
    lines = []
    for task in sorted(Path(f"/proc/{pid}/task").glob("*"), key=lambda p: int(p.name)):
        def read(name: str, task=task) -> str:
            try:
                return (task / name).read_text().strip()
            except OSError as exc:
                return f"({exc.strerror})"
        stat = read("stat")
        state = stat.rsplit(")", 1)[-1].split()[0] if ")" in stat else "?"
        lines.append(f"thread {task.name} {read('comm')!r} state {state} wchan {read('wchan')}")
        stack = read("stack")
        if stack and not stack.startswith("("):
            lines += ["    " + line for line in stack.splitlines()[:12]]
    return "\n".join(lines) or f"(no /proc/{pid}/task: the process has ended)"


def scrape_port(port: int, timeout: float = 2.0) -> dict[str, float]:
    """{'metric{label="v",...}': value} from the /metrics on 127.0.0.1:`port`; {} if
    unreachable."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=timeout) as r:
            text = r.read().decode()
    except OSError:
        return {}
    out: dict[str, float] = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            labels = ",".join(f'{k}="{v}"' for k, v in sorted(s.labels.items()))
            out[f"{s.name}{{{labels}}}" if labels else s.name] = float(s.value)
    return out
