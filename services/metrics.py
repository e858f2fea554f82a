"""Prometheus helpers shared by every service: one registry per service, one /metrics server.

Metric names follow `vtt_<service>_<what>_<unit>` (counters get Prometheus' `_total`):

    m = ServiceMetrics("replay")
    steps = m.counter("steps_inserted", "steps stored")          # vtt_replay_steps_inserted_total
    size = m.gauge("size", "steps", "steps resident")            # vtt_replay_size_steps
    lat = m.histogram("ingest_latency", "seconds", "receive->ack")  # vtt_replay_ingest_latency_seconds
    server = MetricsServer(9100, [m.registry])                   # http://127.0.0.1:9100/metrics

Prometheus conventions kept here: a gauge never ends in `_count`, `_total` or `_info`
(`vtt_build_info` is the one info-style gauge: value 1, facts in labels); a state is one
gauge with a label per state (1 for the current one, 0 for the others), not a number code;
a labelled counter gets every known label value up front (`known=`), so it reads 0 rather
than "No data" on a healthy run.

Each /metrics endpoint (a MetricsServer) adds the process, platform and GC collectors and
`vtt_build_info{version,python,torch}` once, however many service registries it serves:
local mode serves the replay's, the learner's and the actor's registries from one endpoint
(pass them all) without duplicate series. `serve_metrics` is how a process opens its
endpoint: each role has a default port (`DEFAULT_PORTS`), so metrics are on unless -1.
"""

from __future__ import annotations

import errno
import itertools
import platform
import re
from collections.abc import Iterable, Mapping, Sequence

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    start_http_server,
)
from prometheus_client.core import GaugeMetricFamily

from services.errors import UserError

_NAME = re.compile(r"[a-z][a-z0-9_]*")
UNITS = (
    "seconds",
    "bytes",
    "steps",
    "episodes",
    "windows",
    "chunks",
    "batches",
    "actors",
    "ratio",
    "per_second",
    "version",
)
_NOT_GAUGE = ("_total", "_count", "_sum", "_bucket", "_info", "_created")
LATENCY_BUCKETS = (
    0.0005,
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
)


def _check(part: str, what: str) -> str:
    if not _NAME.fullmatch(part):
        raise ValueError(f"metric {what} {part!r} must be snake_case [a-z][a-z0-9_]*")
    return part


class ServiceMetrics:
    """A registry for one service and builders that enforce the naming scheme."""

    def __init__(self, service: str, registry: CollectorRegistry | None = None):
        self.service = _check(service, "service")
        self.registry = registry if registry is not None else CollectorRegistry()

    def name(self, what: str, unit: str | None) -> str:
        base = f"vtt_{self.service}_{_check(what, 'name')}"
        if unit is None:
            return base
        if unit not in UNITS:
            raise ValueError(f"metric unit {unit!r} not one of {UNITS}")
        return f"{base}_{unit}"

    def counter(
        self,
        what: str,
        doc: str,
        labels: Sequence[str] = (),
        known: Mapping[str, Iterable[str]] | None = None,
    ) -> Counter:
        """A counter `vtt_<service>_<what>_total`.

        `known` maps each label to all its values: every combination is created at 0 now,
        so `rate()` and `sum by (label)` read 0 on a healthy run instead of "No data".
        """
        c = Counter(self.name(what, None), doc, list(labels), registry=self.registry)
        if known is not None:
            preset(c, labels, known)
        return c

    def gauge(self, what: str, unit: str | None, doc: str, labels: Sequence[str] = ()) -> Gauge:
        """A gauge `vtt_<service>_<what>[_<unit>]`; a state is a gauge labelled by state."""
        name = self.name(what, unit)
        if name.endswith(_NOT_GAUGE):
            raise ValueError(f"gauge {name!r}: the suffixes {_NOT_GAUGE} belong to other types")
        return Gauge(name, doc, list(labels), registry=self.registry)

    def histogram(
        self, what: str, unit: str, doc: str, labels: Sequence[str] = (), buckets=LATENCY_BUCKETS
    ) -> Histogram:
        return Histogram(
            self.name(what, unit), doc, list(labels), registry=self.registry, buckets=buckets
        )


def preset(metric, labels: Sequence[str], known: Mapping[str, Iterable[str]]) -> None:
    """Create `metric`'s child for every combination of the `known` label values."""
    if set(known) != set(labels):
        raise ValueError(f"known= must give values for exactly the labels {list(labels)}")
    values = [list(known[name]) for name in labels]
    for combo in itertools.product(*values):
        metric.labels(*combo)


class Bound:
    """A labelled metric with some labels fixed (an actor's `actor_id`):
    `.labels(**rest)` gives the child."""

    def __init__(self, metric, **fixed: str):
        self.metric = metric
        self.fixed = fixed

    def labels(self, **rest: str):
        return self.metric.labels(**self.fixed, **rest)


def versions() -> dict[str, str]:
    """What `vtt_build_info` reports: this package's, Python's and torch's versions."""
    from importlib import metadata

    out = {}
    for label, dist in (("version", "vtt-slac"), ("torch", "torch")):
        try:
            out[label] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[label] = "unknown"
    out["python"] = platform.python_version()
    return {k: out[k] for k in ("version", "python", "torch")}


class _BuildInfo:
    """`vtt_build_info{version,python,torch} 1`: the one info-style gauge."""

    def __init__(self):
        self.labels = versions()

    def collect(self):
        g = GaugeMetricFamily(
            "vtt_build_info", "vtt-slac build: package, Python and torch versions (always 1)",
            labels=list(self.labels),
        )
        g.add_metric(list(self.labels.values()), 1.0)
        yield g


class _Union:
    """A collector yielding the metrics of several registries (local mode: one endpoint)."""

    def __init__(self, registries: Iterable[CollectorRegistry]):
        self.registries = list(registries)

    def collect(self):
        for r in self.registries:
            yield from r.collect()


class MetricsServer:
    """Serve registries on http://<addr>:<port>/metrics in a daemon thread; port 0 picks one."""

    def __init__(self, port: int, registries: Iterable[CollectorRegistry], addr: str = "127.0.0.1"):
        if not 0 <= int(port) <= 65535:
            raise UserError(f"--metrics-port must be in 0..65535 (or -1: none), got {port}")
        registry = CollectorRegistry(auto_describe=False)
        registry.register(_Union(registries))
        # once per endpoint, not per service: local mode serves three registries here
        ProcessCollector(registry=registry)
        PlatformCollector(registry=registry)
        GCCollector(registry=registry)
        registry.register(_BuildInfo())
        self._server, self._thread = start_http_server(int(port), addr=addr, registry=registry)
        self.addr = addr
        self.port = int(self._server.server_port)

    @property
    def url(self) -> str:
        return f"http://{self.addr}:{self.port}/metrics"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


# Each role's default /metrics port (deploy/prometheus/*.yml scrapes these): a default that
# is taken moves to the next free port above it (a second actor on a host gets 9111), so a
# process never fails for a port nobody asked for; a port given explicitly must be free.
DEFAULT_PORTS = {"local": 9100, "replay": 9101, "learner": 9102, "actor": 9110}
PORTS_TRIED = 32  # a default and the ports above it, before any free port is taken


def serve_metrics(port: int | None, registries: Iterable[CollectorRegistry], role: str,
                  addr: str = "127.0.0.1") -> MetricsServer | None:
    """The /metrics endpoint of a process: `port` None takes the role's default (or the next
    free port above it), -1 none, 0 any free port, N exactly N (UserError if it is taken)."""
    registries = list(registries)
    if port is not None and port < 0:
        return None
    if port is not None:
        try:
            return MetricsServer(port, registries, addr=addr)
        except OSError as exc:
            raise UserError(f"--metrics-port {port} on {addr}: {exc.strerror or exc}") from exc
    first = DEFAULT_PORTS[role]
    for candidate in range(first, first + PORTS_TRIED):
        try:
            return MetricsServer(candidate, registries, addr=addr)
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise UserError(f"metrics endpoint on {addr}: {exc.strerror or exc}") from exc
    return MetricsServer(0, registries, addr=addr)
