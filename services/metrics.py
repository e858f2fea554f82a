"""Prometheus helpers shared by every service: one registry per service, one /metrics server.

Metric names follow `vtt_<service>_<what>_<unit>` (counters get Prometheus' `_total`):

    m = ServiceMetrics("replay")
    steps = m.counter("steps_inserted", "steps stored")          # vtt_replay_steps_inserted_total
    size = m.gauge("size", "steps", "steps resident")            # vtt_replay_size_steps
    lat = m.histogram("ingest_latency", "seconds", "receive->ack")  # vtt_replay_ingest_latency_seconds
    server = MetricsServer(9100, [m.registry])                   # http://127.0.0.1:9100/metrics

Local mode serves several services' registries from one endpoint (pass them all).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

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
    "info",
    "version",
    "count",
)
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

    def counter(self, what: str, doc: str, labels: Sequence[str] = ()) -> Counter:
        """A counter `vtt_<service>_<what>_total`."""
        return Counter(self.name(what, None), doc, list(labels), registry=self.registry)

    def gauge(self, what: str, unit: str, doc: str, labels: Sequence[str] = ()) -> Gauge:
        return Gauge(self.name(what, unit), doc, list(labels), registry=self.registry)

    def histogram(
        self, what: str, unit: str, doc: str, labels: Sequence[str] = (), buckets=LATENCY_BUCKETS
    ) -> Histogram:
        return Histogram(
            self.name(what, unit), doc, list(labels), registry=self.registry, buckets=buckets
        )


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
            raise ValueError(f"metrics port must be in 0..65535, got {port}")
        registry = CollectorRegistry(auto_describe=False)
        registry.register(_Union(registries))
        self._server, self._thread = start_http_server(int(port), addr=addr, registry=registry)
        self.addr = addr
        self.port = int(self._server.server_port)

    @property
    def url(self) -> str:
        return f"http://{self.addr}:{self.port}/metrics"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
