"""`vtt bench system`: replay, learner and K actor processes on loopback; report the flow.

    vtt bench system --actors 2 --seconds 60 --json

Starts a Zenoh router (`vtt router`), `vtt replay`, `vtt learner` (cpu preset, or a
smaller net with --tiny) and K `vtt actor` processes, all as separate OS processes talking over
127.0.0.1, lets them run for `--seconds` after the first weights reach the actors, and reports
from their /metrics endpoints: env steps/s (all actors), learner updates/s, weight versions
received by each actor and their policy lag. The last stdout line is one JSON object.

`Cluster` is the process harness (also used by tests/services): it picks free ports, starts
and kills processes, and scrapes their metrics.
"""

from __future__ import annotations

import argparse
import json

from services.errors import UserError

COMMAND = ("bench", "system")
HELP = "replay + learner + K actor processes on loopback: env steps/s, updates/s, policy lag"

class Cluster:
    """Separate OS processes of one run on loopback, routed by `vtt router`."""

    def __init__(self, workdir, run: str = "bench", task: str = "reach",
                 agent_args: list[str] | None = None):
        import socket
        import sys
        from pathlib import Path

        def free_port() -> int:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                return s.getsockname()[1]

        self._free_port = free_port
        self.python = sys.executable
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.run = run
        self.task = task
        self.agent_args = list(agent_args or [])
        self.router_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.procs: dict[str, object] = {}
        self.metrics_ports: dict[str, int] = {}
        self.logs: dict[str, object] = {}

    # ------------------------------------------------------------------ processes
    def spawn(self, name: str, argv: list[str], metrics: bool = True):
        import os
        import subprocess

        if metrics:
            port = self._free_port()
            self.metrics_ports[name] = port
            argv = [*argv, "--metrics-port", str(port)]
        log = open(self.workdir / f"{name}.log", "ab")  # noqa: SIM115 - closed in stop()
        self.logs[name] = log
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)
        return self.procs[name]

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
        import signal

        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGKILL if sig is None else sig)
        return proc.wait(timeout=60)

    def alive(self, name: str) -> bool:
        proc = self.procs.get(name)
        return proc is not None and proc.poll() is None

    def stop(self, timeout_s: float = 20.0) -> None:
        """SIGTERM everything, one group at a time: every actor at once (while the replay still
        acks), then the learner, the replay and the router; whatever a group leaves running
        after `timeout_s` is killed."""
        import signal
        import time

        order = ["learner", "replay", "router"]
        groups = [[n for n in self.procs if n not in order]] + [[n] for n in order]
        for group in groups:
            procs = [self.procs[n] for n in group if n in self.procs]
            for proc in procs:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
            until = time.monotonic() + timeout_s
            for proc in procs:
                try:
                    proc.wait(timeout=max(0.1, until - time.monotonic()))
                except Exception:
                    proc.kill()
                    proc.wait(timeout=10)
        self.procs.clear()
        for log in self.logs.values():
            log.close()

    def log_tail(self, name: str, chars: int = 3000) -> str:
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    # ------------------------------------------------------------------ metrics
    def scrape(self, name: str, timeout: float = 2.0) -> dict[str, float]:
        """{'metric{label="v",...}': value} from a process's /metrics; {} if unreachable."""
        import urllib.request

        from prometheus_client.parser import text_string_to_metric_families

        port = self.metrics_ports.get(name)
        if port is None:
            return {}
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
        import time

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
            f"--- {n}\n{self.log_tail(n, 1500)}" for n in self.logs))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--actors", type=int, default=2, help="actor processes K")
    p.add_argument("--num-envs", type=int, default=1, help="envs per actor")
    p.add_argument("--seconds", type=float, default=60.0, help="measured seconds")
    p.add_argument("--task", default="reach")
    p.add_argument("--tiny", action="store_true", help="a smaller net than the cpu preset")
    p.add_argument("--publish-every", type=int, default=2)
    p.add_argument("--workdir", default=None, help="logs and run folder (default: a temp dir)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import sys
    import tempfile
    import time

    if args.actors < 1 or args.seconds <= 0:
        raise UserError("--actors >= 1 and --seconds > 0 required")
    workdir = args.workdir or tempfile.mkdtemp(prefix="vtt-bench-system-")
    cluster = Cluster(workdir, run="bench", task=args.task,
                      agent_args=["--preset", "tiny"] if args.tiny else [])
    actors = [f"actor-{i}" for i in range(args.actors)]
    try:
        cluster.start_router()
        time.sleep(1.0)
        cluster.start_replay("--capacity-steps", "20000")
        cluster.start_learner("--min-steps", "200", "--pretrain", "5", "--steps", "100000000",
                              "--publish-every", str(args.publish_every), "--eval-every", "0",
                              "--checkpoint-every", "100000")
        for i, a in enumerate(actors):
            cluster.start_actor(a, "--num-envs", str(args.num_envs), "--seed", str(i))
        cluster.wait_for(lambda: all(cluster.total(cluster.scrape(a), "vtt_actor_weights_received_total") >= 1
                                     for a in actors), 600, "first weights at every actor")
        t0 = time.monotonic()
        start = {a: cluster.scrape(a) for a in actors}
        start_l = cluster.scrape("learner")
        time.sleep(args.seconds)
        dt = time.monotonic() - t0
        end = {a: cluster.scrape(a) for a in actors}
        end_l = cluster.scrape("learner")
        replay = cluster.scrape("replay")
    finally:
        cluster.stop()

    def delta(a, name):
        return cluster.total(end[a], name) - cluster.total(start[a], name)

    steps = sum(delta(a, "vtt_actor_env_steps_total") for a in actors)
    updates = (cluster.total(end_l, "vtt_learner_step")
               - cluster.total(start_l, "vtt_learner_step"))
    result = {
        "actors": args.actors,
        "num_envs": args.num_envs,
        "seconds": round(dt, 1),
        "net": "tiny" if args.tiny else "cpu",
        "env_steps_per_s": round(steps / dt, 1),
        "updates_per_s": round(updates / dt, 2),
        "weights_version_learner": int(cluster.total(end_l, "vtt_learner_weights_version")),
        "versions_received": {a: int(cluster.total(end[a], "vtt_actor_weights_received_total"))
                              for a in actors},
        "policy_lag": {a: int(cluster.total(end[a], "vtt_actor_policy_lag_version"))
                       for a in actors},
        "resends": int(sum(cluster.total(end[a], "vtt_actor_resends_total") for a in actors)),
        "replay_steps_inserted": int(cluster.total(replay, "vtt_replay_steps_inserted_total")),
        "replay_rejected": int(cluster.total(replay, "vtt_replay_rejected_total")),
        "workdir": str(workdir),
    }
    print(f"system: {result['env_steps_per_s']} env steps/s over {args.actors} actors, "
          f"{result['updates_per_s']} updates/s, versions {result['versions_received']}, "
          f"lag {result['policy_lag']}", file=sys.stderr)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
