"""The Grafana dashboard against a live run: every metric a panel queries is exported.

A short real `vtt local` (the tiny agent of tests/services/local/test_services_local.py) serves
the replay's, the learner's and the actor's registries on one /metrics endpoint; the test
scrapes it over HTTP while the run trains, then checks each PromQL `expr` of
deploy/grafana/vtt-slac.json: the metrics it names are exported, the labels it groups by or
prints in its legend exist, and its label matchers select something. It also checks the
Prometheus conventions of issue 16: `vtt_build_info`, the learner's phase as a labelled
gauge, labelled counters pre-initialised to 0, `actor_id` on actor series, the process
collectors once per endpoint, no gauge named `*_count`/`*_info`.
"""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
import threading
import time
import urllib.request
from collections import defaultdict
from importlib import metadata
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from proto.errors import REASONS
from proto.messages import ACK_STATUSES
from tests.conftest import terminate

ROOT = Path(__file__).resolve().parents[2]
DASHBOARD = ROOT / "deploy" / "grafana" / "vtt-slac.json"
PHASES = {"collect", "pretrain", "slac", "done"}
# labels Prometheus adds at scrape time (job, instance) or that histograms carry (le)
SCRAPE_LABELS = {"job", "instance", "le"}
METRIC = re.compile(r"\b((?:vtt|process|python)_[A-Za-z0-9_]*)")
MATCHER = re.compile(r"\b((?:vtt|process|python)_[A-Za-z0-9_]*)\{([^}]*)\}")
PROMQL_WORDS = {"by", "without", "on", "ignoring", "group_left", "group_right"}


# ---------------------------------------------------------------------- the dashboard
def dashboard_targets() -> list[tuple[str, dict]]:
    """(panel title, target) for every query of every panel, rows included."""
    out = []

    def walk(panels):
        for p in panels:
            walk(p.get("panels", []))
            out.extend((p["title"], t) for t in p.get("targets", []) if t.get("expr"))

    walk(json.loads(DASHBOARD.read_text())["panels"])
    return out


def queried_metrics(expr: str) -> set[str]:
    """The metric names an expression reads, as exported sample names (a histogram's
    `_bucket` stays: it is what /metrics serves)."""
    return set(METRIC.findall(expr))


def grouping_labels(expr: str, legend: str) -> set[str]:
    labels = set()
    for group in re.findall(r"\b(?:by|without|on|ignoring)\s*\(([^)]*)\)", expr):
        labels |= {x.strip() for x in group.split(",") if x.strip()}
    labels |= set(re.findall(r"\{\{\s*(\w+)\s*\}\}", legend))
    return labels - SCRAPE_LABELS - PROMQL_WORDS


def family_name(sample: str, families: dict) -> str:
    for suffix in ("_bucket", "_sum", "_count", "_created", "_total"):
        base = sample.removesuffix(suffix)
        if base != sample and base in families:
            return base
    return sample


# ---------------------------------------------------------------------- the live run
def scrape(url: str) -> tuple[dict, list]:
    """{family name: type} and [(sample name, labels, value)] of one /metrics read."""
    with urllib.request.urlopen(url, timeout=5) as r:
        text = r.read().decode()
    families, samples = {}, []
    for fam in text_string_to_metric_families(text):
        families[fam.name] = fam.type
        samples.extend((s.name, dict(s.labels), float(s.value)) for s in fam.samples)
    return families, samples


def value(samples, name: str, **labels) -> float | None:
    for n, ls, v in samples:
        if n == name and all(ls.get(k) == x for k, x in labels.items()):
            return v
    return None


def ready(samples) -> bool:
    """The learner is in SAC (both loss panels have terms) and the actor has weights."""
    terms = {ls.get("term", "") for n, ls, _ in samples if n == "vtt_learner_loss"}
    return (value(samples, "vtt_learner_phase", phase="slac") == 1.0
            and (value(samples, "vtt_learner_updates_total", kind="sac") or 0) > 0
            and any(t.startswith("model/") for t in terms)
            and any(t.startswith("sac/") for t in terms)
            and (value(samples, "vtt_actor_policy_version") or 0) >= 1)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The last /metrics of a tiny `vtt local` once it is training SAC (then SIGTERM)."""
    runs = tmp_path_factory.mktemp("runs")
    cmd = [sys.executable, "-m", "services.cli", "local", "--recipe", "smoke", "--steps", "100000",
           "--min-steps",
           "60", "--pretrain", "2", "--eval-every", "0", "--eval-episodes", "1",
           "--updates-per-step", "0.05", "--threads", "1", "--runs", str(runs),
           "--metrics-port", "0", "--progress-every", "5",
           "--preset", "tiny"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    lines: list[str] = []
    url: list[str] = []
    found = threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            m = re.search(r"metrics=(http://\S+/metrics)", line)
            if m and not url:
                url.append(m.group(1))
                found.set()
        found.set()

    threading.Thread(target=read, daemon=True).start()
    last = None
    try:
        assert found.wait(180) and url, "no metrics URL printed:\n" + "".join(lines)[-3000:]
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                last = scrape(url[0])
            except OSError:
                last = None
            if last is not None and ready(last[1]):
                break
            time.sleep(1.0)
        assert proc.poll() is None, "vtt local exited early:\n" + "".join(lines)[-3000:]
        assert last is not None and ready(last[1]), (
            "never reached SAC with weights at the actor:\n" + "".join(lines)[-3000:])
    finally:
        terminate(proc, 60)
    assert proc.returncode == 0, "".join(lines)[-3000:]
    return last


# ---------------------------------------------------------------------- the checks
def test_every_metric_a_dashboard_panel_queries_is_exported(live):
    families, samples = live
    exported = {n for n, _, _ in samples}
    labels_of = defaultdict(set)
    values_of = defaultdict(lambda: defaultdict(set))
    for n, ls, _ in samples:
        labels_of[n] |= set(ls)
        for k, v in ls.items():
            values_of[n][k].add(v)
    targets = dashboard_targets()
    assert len(targets) >= 20, "the dashboard lost its panels"
    missing, unlabelled, unmatched = [], [], []
    for title, t in targets:
        names = queried_metrics(t["expr"])
        assert names, f"{title}: no vtt_/process_ metric in {t['expr']!r}"
        for name in names:
            if name not in exported:
                missing.append(f"{title}: {name} ({family_name(name, families)})")
        have = set().union(*(labels_of[n] for n in names))
        for label in grouping_labels(t["expr"], t.get("legendFormat", "")):
            if label not in have:
                unlabelled.append(f"{title}: label {label!r} on none of {sorted(names)}")
        for name, body in MATCHER.findall(t["expr"]):
            for label, op, pattern in re.findall(r'(\w+)\s*(=~|!~|!=|=)\s*"([^"]*)"', body):
                vals = values_of[name][label]
                if op == "=~":
                    hit = any(re.fullmatch(pattern, v) for v in vals)
                elif op == "=":
                    hit = pattern in vals
                else:
                    hit = True
                if not hit:
                    unmatched.append(f"{title}: {name}{{{label}{op}{pattern!r}}} selects none of "
                                     f"{sorted(vals)}")
    assert not missing, "queried but not exported:\n" + "\n".join(missing)
    assert not unlabelled, "\n".join(unlabelled)
    assert not unmatched, "\n".join(unmatched)


def test_build_info_and_process_collectors_once_per_endpoint(live):
    families, samples = live
    build = [(ls, v) for n, ls, v in samples if n == "vtt_build_info"]
    assert len(build) == 1, build  # three service registries, one endpoint, one series
    labels, v = build[0]
    assert v == 1.0 and families["vtt_build_info"] == "gauge"
    assert labels == {"version": metadata.version("vtt-slac"),
                      "python": platform.python_version(),
                      "torch": metadata.version("torch")}
    for name in ("process_cpu_seconds_total", "process_resident_memory_bytes", "python_info"):
        assert sum(n == name for n, _, _ in samples) == 1, name
    seen = set()
    for n, ls, _ in samples:  # no duplicate series anywhere
        key = (n, tuple(sorted(ls.items())))
        assert key not in seen, key
        seen.add(key)


def test_learner_phase_is_a_labelled_gauge(live):
    families, samples = live
    assert families["vtt_learner_phase"] == "gauge"
    phase = {ls["phase"]: v for n, ls, v in samples if n == "vtt_learner_phase"}
    assert set(phase) == PHASES
    assert phase == {"collect": 0.0, "pretrain": 0.0, "slac": 1.0, "done": 0.0}
    assert "vtt_learner_phase_info" not in families and "vtt_learner_step_count" not in families
    assert value(samples, "vtt_learner_step") >= 3  # 2 pre-training updates, then SAC
    assert value(samples, "vtt_learner_collect_blocked") == 0.0


def test_labelled_counters_are_preinitialised_and_actor_series_carry_actor_id(live):
    families, samples = live
    for service in ("replay", "actor"):
        name = f"vtt_{service}_rejected_total"
        reasons = {ls["reason"] for n, ls, _ in samples if n == name}
        assert reasons == set(REASONS), (name, set(REASONS) ^ reasons)
        assert value(samples, name, reason="bad_digest") == 0.0  # never on a healthy run
    acks = {ls["status"] for n, ls, _ in samples if n == "vtt_actor_acks_total"}
    assert acks == set(ACK_STATUSES)
    kinds = {ls["kind"] for n, ls, _ in samples if n == "vtt_replay_samples_served_total"}
    assert kinds == {"model", "sac", "misaligned"}
    kinds = {ls["kind"] for n, ls, _ in samples if n == "vtt_learner_updates_total"}
    assert kinds == {"model", "sac", "alignment"}
    actor = [(n, ls) for n, ls, _ in samples if n.startswith("vtt_actor_")]
    assert actor and all(ls.get("actor_id") == "local-0" for _, ls in actor), [
        n for n, ls in actor if "actor_id" not in ls]


def test_gauges_follow_prometheus_suffix_conventions(live):
    families, _ = live
    for name, kind in families.items():
        if kind == "gauge" and name.startswith("vtt_") and name != "vtt_build_info":
            assert not name.endswith(("_count", "_info", "_total", "_sum", "_bucket")), name


# ---------------------------------------------------------------------- one service alone
def test_a_distributed_service_endpoint_exports_build_info_and_process_metrics():
    """`vtt replay|learner|actor` serve one registry each: the same extras as local mode."""
    from services.metrics import MetricsServer, ServiceMetrics

    m = ServiceMetrics("learner")
    m.gauge("step", None, "updates so far").set(3)
    server = MetricsServer(0, [m.registry])
    try:
        families, samples = scrape(server.url)
    finally:
        server.close()
    assert value(samples, "vtt_learner_step") == 3.0
    assert [v for n, _, v in samples if n == "vtt_build_info"] == [1.0]
    assert value(samples, "process_cpu_seconds_total") is not None


def test_gauges_named_like_other_types_are_refused():
    from services.metrics import ServiceMetrics

    m = ServiceMetrics("learner")
    for what, unit in (("step", "count"), ("phase", "info"), ("x_count", None),
                       ("y_info", None), ("z_total", None)):
        with pytest.raises(ValueError):
            m.gauge(what, unit, "no")
    with pytest.raises(ValueError, match="exactly the labels"):
        m.counter("rejected", "no", ["reason"], known={"kind": ["a"]})
