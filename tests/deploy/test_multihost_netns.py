"""Many hosts, for real: one Linux network namespace per host (`ip netns`), joined by a
bridge in a namespace of its own, so the test's traffic never touches this machine's
network. Hosts: the router (`vtt router` with deploy/zenohd/router-tls.json5: mutual TLS,
per-role ACL), the replay + learner, and two actor hosts. A short reach training runs across
them: weights reach both actor hosts; killing one actor host's process (kill -9) leaves the
rest training. Everything (processes, namespaces and their devices) is torn down at the end,
failure or not. Needs root and `ip`; skipped with a reason where namespaces cannot be made.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import terminate

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

REPO = Path(__file__).resolve().parents[2]
AGENT = ["--preset", "tiny"]
LEARNER = ["--min-steps", "100", "--pretrain", "2", "--steps", "100000000", "--publish-every",
           "2", "--eval-every", "0", "--checkpoint-every", "50", "--prefetch", "1",
           "--threads", "1"]
ACTOR = ["--max-episode-steps", "40", "--chunk-steps", "8", "--resend-after", "1"]
HOSTS = ("router", "learn", "act1", "act2")  # learn: the replay and the learner
METRICS = {"replay": 9101, "learner": 9102, "a1": 9110, "a2": 9111}


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30,
                          check=check)


class Network:
    """Namespaces <p>-<host> on a bridge in <p>-sw, addresses 10.<a>.<b>.1.. in HOSTS order."""

    def __init__(self, hosts: tuple[str, ...] = HOSTS):
        self.hosts = hosts
        self.prefix = f"vtt{os.getpid() % 100000}"
        a, b = random.randint(200, 250), random.randint(0, 255)
        self.subnet = f"10.{a}.{b}.0/24"
        self.addr = {h: f"10.{a}.{b}.{i + 1}" for i, h in enumerate(hosts)}
        self.ns = {h: f"{self.prefix}-{h}" for h in hosts}
        self.switch = f"{self.prefix}-sw"
        self.made: list[str] = []

    def up(self) -> None:
        sw = self.switch
        self._add(sw)
        _ip("-n", sw, "link", "add", "br0", "type", "bridge")
        _ip("-n", sw, "link", "set", "br0", "up")
        for i, host in enumerate(self.hosts):
            ns = self.ns[host]
            self._add(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            port = f"p{i}"
            _ip("-n", sw, "link", "add", port, "type", "veth", "peer", "name", "eth0",
                "netns", ns)
            _ip("-n", sw, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[host]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")

    def _add(self, ns: str) -> None:
        _ip("netns", "del", ns, check=False)  # a leftover of a killed run
        _ip("netns", "add", ns)
        self.made.append(ns)

    def down(self) -> None:
        for ns in reversed(self.made):  # deleting a namespace deletes its devices
            _ip("netns", "del", ns, check=False)
        self.made.clear()

    def exec(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def reaches(self, src: str, dst: str, port: int) -> bool:
        """A TCP connection from host `src` to host `dst`'s `port` succeeds."""
        probe = f"import socket; socket.create_connection(('{self.addr[dst]}', {port}), 5)"
        r = subprocess.run(self.exec(src, [sys.executable, "-c", probe]), capture_output=True,
                           timeout=30)
        return r.returncode == 0


@pytest.fixture
def network():
    yield from make_network(HOSTS)


def make_network(hosts: tuple[str, ...]):
    """The namespaces of `hosts` for one test (a generator for a fixture), torn down after."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not on PATH")
    net = Network(hosts)
    try:
        try:
            net.up()
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot make network namespaces here: {exc.stderr.strip()[:200]}")
        yield net
    finally:
        net.down()
    assert not [n for n in _ip("netns", "list").stdout.split() if n.startswith(net.prefix)]


class Hosts:
    """Processes started inside the namespaces; all killed at the end."""

    def __init__(self, net: Network, workdir: Path, metrics: dict[str, int] | None = None):
        self.net, self.workdir = net, workdir
        self.metrics_ports = METRICS if metrics is None else metrics
        self.procs: dict[str, tuple[str, subprocess.Popen]] = {}
        self.logs: dict[str, object] = {}

    def start(self, name: str, host: str, *args: str) -> None:
        log = open(self.workdir / f"{name}.log", "wb")  # noqa: SIM115 - closed in stop()
        self.logs[name] = log
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        argv = self.net.exec(host, [sys.executable, "-m", "services.cli", *args])
        self.procs[name] = (host, subprocess.Popen(argv, cwd=REPO, stdout=log,
                                                   stderr=subprocess.STDOUT, env=env))

    def kill(self, name: str) -> None:
        _host, proc = self.procs.pop(name)
        proc.send_signal(signal.SIGKILL)  # `ip netns exec` execs: this is the vtt process
        proc.wait(timeout=30)

    def stop(self) -> None:
        for name in [n for n in self.procs if n.startswith("a")] + ["learner", "replay",
                                                                    "router"]:
            if name not in self.procs:
                continue
            _host, proc = self.procs.pop(name)
            terminate(proc, 30)
        for log in self.logs.values():
            log.close()

    def tail(self, name: str, chars: int = 2000) -> str:
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    def scrape(self, name: str) -> dict[str, float]:
        """`name`'s /metrics, read from inside its own namespace; {} if unreachable."""
        from prometheus_client.parser import text_string_to_metric_families

        host, _proc = self.procs[name]
        probe = ("import sys, urllib.request; sys.stdout.write(urllib.request.urlopen("
                 f"'http://127.0.0.1:{self.metrics_ports[name]}/metrics', timeout=3)"
                 ".read().decode())")
        r = subprocess.run(self.net.exec(host, [sys.executable, "-c", probe]),
                           capture_output=True, text=True, timeout=30)
        if r.returncode != 0:
            return {}
        out: dict[str, float] = {}
        for fam in text_string_to_metric_families(r.stdout):
            for s in fam.samples:
                out[s.name] = out.get(s.name, 0.0) + float(s.value)  # summed over labels
        return out

    def metric(self, name: str, metric: str) -> float:
        return self.scrape(name).get(metric, 0.0)

    def wait_for(self, predicate, timeout: float, what: str, may_exit: tuple[str, ...] = ()):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            dead = [n for n, (_h, p) in self.procs.items()
                    if p.poll() is not None and n not in may_exit]
            if dead:
                pytest.fail(f"while waiting for {what}: {dead} exited\n" + "\n".join(
                    f"--- {n}\n{self.tail(n)}" for n in dead))
            time.sleep(1.0)
        pytest.fail(f"timed out after {timeout}s waiting for {what}\n" + "\n".join(
            f"--- {n}\n{self.tail(n, 1500)}" for n in self.logs))


def _client_configs(certs: Path, out: Path) -> dict[str, Path]:
    """deploy/zenohd/client-tls.json5 per role, pointed at the test certificates."""
    text = (REPO / "deploy" / "zenohd" / "client-tls.json5").read_text()
    paths = {}
    for role in ("replay", "learner", "actor"):
        path = out / f"client-{role}.json5"
        path.write_text(text.replace("/etc/vtt/tls/ca.pem", str(certs / "ca.pem"))
                        .replace("/etc/vtt/tls/client/", f"{certs / role}/"))
        paths[role] = path
    return paths


def test_training_across_four_hosts_survives_losing_an_actor_host(network, cert_factory,
                                                                  tmp_path):
    net = network
    certs = cert_factory(tmp_path / "tls", san=f"IP:{net.addr['router']}")
    clients = _client_configs(certs, tmp_path)
    endpoint = f"tls/{net.addr['router']}:7447"
    tls = "transport/link/tls"
    hosts = Hosts(net, tmp_path)
    try:
        hosts.start("router", "router", "router",
                    "--config", str(REPO / "deploy" / "zenohd" / "router-tls.json5"),
                    "--listen", endpoint,
                    "--set", f'{tls}/root_ca_certificate="{certs / "ca.pem"}"',
                    "--set", f'{tls}/listen_certificate="{certs / "router" / "cert.pem"}"',
                    "--set", f'{tls}/listen_private_key="{certs / "router" / "key.pem"}"')
        hosts.wait_for(lambda: "vtt router: up" in hosts.tail("router"), 30, "the router")
        assert "tls=on mtls=on acl=on" in hosts.tail("router")
        for host in HOSTS[1:]:
            assert net.reaches(host, "router", 7447), f"{host} cannot reach the router"
        for host in HOSTS:  # the hosts' only network is the test's bridge: no default route
            routes = _ip("-n", net.ns[host], "route", "show").stdout.strip().splitlines()
            assert len(routes) == 1 and routes[0].startswith(net.subnet), routes
        common = ["--run", "mh", "--connect", endpoint, "--task", "reach"]
        hosts.start("replay", "learn", "replay", *common, "--mode", "client",
                    "--zenoh-config", str(clients["replay"]), "--capacity-steps", "20000",
                    "--no-fsync", "--metrics-port", str(METRICS["replay"]))
        hosts.start("learner", "learn", "learner", *common, *AGENT, *LEARNER,
                    "--zenoh-config", str(clients["learner"]), "--run-dir",
                    str(tmp_path / "learner"), "--metrics-port", str(METRICS["learner"]))
        for i, (name, host) in enumerate((("a1", "act1"), ("a2", "act2"))):
            hosts.start(name, host, "actor", *common, *AGENT, *ACTOR, "--actor-id", name,
                        "--seed", str(i), "--zenoh-config", str(clients["actor"]),
                        "--metrics-port", str(METRICS[name]))

        # the learner trains on both hosts' steps; its weights reach both actor hosts
        hosts.wait_for(lambda: all(hosts.metric(a, "vtt_actor_weights_received_total") >= 3
                                   for a in ("a1", "a2")), 420,
                       "three weight versions at both actor hosts")
        assert hosts.metric("learner", "vtt_learner_step") > 0
        assert hosts.metric("replay", "vtt_replay_steps_inserted_total") > 0
        for a in ("a1", "a2"):
            assert hosts.metric(a, "vtt_actor_policy_version") >= 2

        # lose actor host 1: the others go on (router, replay, learner, actor host 2)
        hosts.kill("a1")
        before = {"learner": hosts.metric("learner", "vtt_learner_step"),
                  "replay": hosts.metric("replay", "vtt_replay_steps_inserted_total"),
                  "a2": hosts.metric("a2", "vtt_actor_env_steps_total"),
                  "weights": hosts.metric("a2", "vtt_actor_weights_received_total")}
        hosts.wait_for(lambda: (
            hosts.metric("learner", "vtt_learner_step") >= before["learner"] + 4
            and hosts.metric("replay", "vtt_replay_steps_inserted_total") > before["replay"]
            and hosts.metric("a2", "vtt_actor_env_steps_total") > before["a2"]
            and hosts.metric("a2", "vtt_actor_weights_received_total") > before["weights"]),
            300, "training to go on after actor host 1 was killed")
        assert all(p.poll() is None for _h, p in hosts.procs.values()), hosts.procs
    finally:
        hosts.stop()
