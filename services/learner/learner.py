"""The learner service: the SLAC learner (`vtt.learning.learner.SlacLearner`) wired to Zenoh.

    learner = Learner(session, LearnerConfig(run="r1", task="reach", run_dir="runs/x"), agent_cfg)
    learner.start()                 # replay client, prefetchers, weights publisher, liveliness
    summary = learner.run(stop_event)
    learner.close()                 # final checkpoint

The schedule (collect, pre-train, SLAC iterations), its counters, evaluation, checkpoints and
logs are the library's `SlacLearner` (its docstring); this service feeds it batches from
`Prefetcher`s (background threads, `prefetch_depth` requests in flight per batch kind, so an
update never waits on the network when data is ready), publishes its weights
(`WeightsPublisher`: announce + a queryable for late joiners; versions never repeat across
restarts), reads the replay's status every `status_every_s` (steps inserted, whether inserts
are held: a replay whose limiter holds inserts before the initial collection can finish is
reported), answers the status query and keeps the Prometheus metrics. The updates-per-env-step
ratio is held by the replay's rate limiter (`samples_per_insert`, see
`services.run_spec.replay_pacing`), not here. `stop` (SIGINT/SIGTERM in `vtt learner`)
ends the loop after the current update; `close()` then checkpoints.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from dataclasses import asdict

import zenoh

from proto import keys
from proto.messages import Status
from proto.signing import load_key
from services.learner.config import LearnerConfig
from services.learner.weights_pub import WeightsPublisher
from services.metrics import ServiceMetrics
from services.progress import PeerLog, Silence, status_fields
from services.replay.client import Prefetcher, ReplayClient
from vtt.config import iteration_batches
from vtt.learning.learner import PHASES, UPDATE_KINDS, Observer, SlacLearner

log = logging.getLogger(__name__)

UPDATE_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class _Metrics(Observer):
    """The learner's Prometheus metrics, told by the library learner what happened."""

    def __init__(self, m: ServiceMetrics):
        self.updates = m.counter("updates", "updates made, by kind", ["kind"],
                                 known={"kind": UPDATE_KINDS})
        self.loss = m.gauge("loss", None, "last value of each loss term", ["term"])
        self.alpha = m.gauge("alpha", None, "SAC temperature")
        self.q = m.gauge("q_value", None, "mean Q of the last SAC batch")
        self.update_s = m.histogram("update", "seconds", "one update step, by kind", ["kind"],
                                    buckets=UPDATE_BUCKETS)
        self.wait_s = m.histogram("batch_wait", "seconds", "time an update waited for its batch",
                                  ["kind"])
        self.version_g = m.gauge("weights", "version", "last weights version published")
        self.step_g = m.gauge("step", None, "updates of any kind so far (kept across --resume)")
        self.env_steps_g = m.gauge("env", "steps", "steps the replay has inserted")
        self.eval_success = m.gauge("eval_success", "ratio", "success rate of the last eval")
        self.eval_return = m.gauge("eval_return", None, "mean return of the last eval")
        self.phase_g = m.gauge("phase", None, "1 for the learner's current phase, 0 for the "
                               "others", ["phase"])
        self.phase("collect")
        self.collect_blocked = m.gauge(
            "collect_blocked", None,
            "1 while the replay's rate limiter holds inserts before the initial collection ends")

    def phase(self, phase: str) -> None:
        if phase not in PHASES:
            raise ValueError(f"learner phase {phase!r} not one of {PHASES}")
        for p in PHASES:
            self.phase_g.labels(phase=p).set(int(p == phase))

    def update(self, kind: str, seconds: float) -> None:
        self.update_s.labels(kind=kind).observe(seconds)
        self.updates.labels(kind=kind).inc()

    def step(self, learner_step: int) -> None:
        self.step_g.set(learner_step)

    def losses(self, losses: dict[str, float]) -> None:
        for k, v in losses.items():
            self.loss.labels(term=k).set(v)

    def sac(self, alpha: float | None, q: float | None) -> None:
        if alpha is not None:
            self.alpha.set(alpha)
        if q is not None:
            self.q.set(q)

    def version(self, version: int) -> None:
        self.version_g.set(version)

    def env_steps(self, env_steps: int) -> None:
        self.env_steps_g.set(env_steps)

    def evaluation(self, result: dict) -> None:
        self.eval_success.set(result["success_rate"])
        self.eval_return.set(result["mean_return"])


class Learner:
    def __init__(self, session: zenoh.Session, cfg: LearnerConfig, agent_cfg,
                 metrics: ServiceMetrics | None = None):
        self.session = session
        self.cfg = cfg
        self.agent_cfg = agent_cfg
        self.metrics = metrics or ServiceMetrics("learner")
        self.m = _Metrics(self.metrics)
        self.core = SlacLearner(cfg.schedule(), agent_cfg, batches=self._batch,
                                observer=self.m, record=asdict(cfg))
        self.collect_blocked = False  # the replay holds inserts below min_env_steps (deadlock)
        self._blocked_logged_at: float | None = None
        self._stop = threading.Event()
        self._entities: list = []
        self._prefetch: dict = {}
        self.actors = PeerLog("actor", log)  # actors' liveliness: joins and leaves are logged
        self.replay_silence = Silence(
            f"answer from replay {cfg.replay_id!r}", cfg.replay_silence_s, log,
            hint=f"is `vtt replay --run {cfg.run} --id {cfg.replay_id}` running and reachable "
                 "from here (--connect)?")
        self.metrics.gauge("replay_silence", "seconds", "seconds the replay has not answered, "
                           "once past --replay-silence (0 while it answers)").set_function(
            self.replay_silence.silent_s)
        self.started = False
        self.closed = False

    # the library learner's state, as the callers read it
    agent = property(lambda self: self.core.agent)
    counters = property(lambda self: self.core.counters)
    env_steps = property(lambda self: self.core.env_steps)
    phase = property(lambda self: self.core.phase)
    wall_before = property(lambda self: self.core.wall_before)
    wall_s = property(lambda self: self.core.wall_s)
    run_dir = property(lambda self: self.core.run_dir)
    train_log = property(lambda self: self.core.train_log)
    last_eval = property(lambda self: self.core.last_eval)
    best = property(lambda self: self.core.best)

    @property
    def deadline(self) -> float | None:
        return self.core.deadline

    @deadline.setter
    def deadline(self, value: float | None) -> None:
        self.core.deadline = value

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Learner:
        if self.started:
            return self
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.client = ReplayClient(self.session, self.cfg.run, slack_s=self.cfg.transfer_slack_s)
        # versions never repeat across restarts: the publisher starts above every version
        # it ever announced from this run folder (recorded before each announce)
        key = load_key(self.cfg.weights_key) if self.cfg.weights_key else None
        self.publisher = WeightsPublisher(self.session, self.cfg.run,
                                          state_path=self.run_dir / "weights_version.json",
                                          key=key).start()
        self.publisher.floor(self.counters["weights_version"])
        self.core.publisher = self.publisher
        self._entities.append(self.session.liveliness().declare_token(
            keys.alive(self.cfg.run, "learner", "learner")))
        self._entities.append(self.session.declare_queryable(
            keys.status(self.cfg.run, "learner", "learner"), self._on_status_query))
        self._entities.append(self.session.liveliness().declare_subscriber(
            keys.alive_all(self.cfg.run, "actor"),
            lambda s: self.actors.update(str(s.key_expr), s.kind == zenoh.SampleKind.PUT),
            history=True))
        for kind, size in iteration_batches(self.agent_cfg).items():
            self._prefetch[kind] = Prefetcher(self.client, kind, size,
                                              depth=self.cfg.prefetch_depth,
                                              timeout=self.cfg.sample_timeout_s)
        t = threading.Thread(target=self._status_loop, daemon=True, name="learner-status")
        t.start()
        self._status_thread = t
        if self.counters["weights_version"] > 0:
            self.publish()  # a resumed learner serves its weights right away
        self.started = True
        return self

    def close(self, checkpoint: bool = True) -> None:
        if self.closed:
            return
        self.closed = True
        self._stop.set()
        self.core.stopping.set()
        for p in self._prefetch.values():
            p._stop.set()
        self.core.close(checkpoint=checkpoint and self.started, logs=self.started)
        for p in self._prefetch.values():
            p.close()
        if self.started:
            self.publisher.close()
        for e in self._entities:
            with contextlib.suppress(Exception):
                e.undeclare()

    def run(self, stop: threading.Event | None = None) -> dict:
        if not self.started:
            self.start()
        return self.core.run(stop)

    def _batch(self, kind: str, stop: threading.Event):
        """The next prefetched batch of `kind`; None when stopped first (or, in the SLAC
        phase, once the budget is reached)."""
        t0 = time.perf_counter()
        while not (stop.is_set() or self._stop.is_set()):
            if self.core.phase == "slac" and self.core.budget_reached():
                return None
            try:
                batch = self._prefetch[kind].get(timeout=0.25)
            except queue.Empty:
                continue
            self.m.wait_s.labels(kind=kind).observe(time.perf_counter() - t0)
            return batch
        return None

    def _status_loop(self) -> None:
        while not self._stop.is_set():
            try:
                fields = self.client.status(self.cfg.replay_id, timeout=2.0)
                self.replay_silence.heard()
                self.core.observe_replay_steps(int(fields["steps_inserted"]),
                                               fields.get("steps"))
                # chunks acted on a version: ours must come after it (a lost run folder)
                self.publisher.floor(int(fields.get("max_policy_version", 0)))
                self._check_collect(fields)
            except Exception as exc:  # the replay away for a while: keep the last count
                log.debug("replay status failed: %s", exc)
                self.replay_silence.check(detail=f"last error: {exc}")
            self._stop.wait(self.cfg.status_every_s)

    def _check_collect(self, fields: dict) -> None:
        """Say so when the initial collection cannot finish: the replay's rate limiter holds
        inserts (it waits for samples) while this learner waits for `min_env_steps` steps
        before its first sample. Neither side moves; the usual cause is a replay `--min-size`
        below the learner's `--min-steps`."""
        blocked = (self.phase == "collect" and bool(fields.get("inserts_blocked"))
                   and self.env_steps < self.cfg.min_env_steps)
        self.collect_blocked = blocked
        self.m.collect_blocked.set(int(blocked))
        if not blocked:
            self._blocked_logged_at = None
            return
        now = time.monotonic()
        if self._blocked_logged_at is not None and now - self._blocked_logged_at < 60.0:
            return
        self._blocked_logged_at = now
        log.error(
            "the initial collection cannot finish: replay %r holds inserts at %d steps "
            "(its rate limiter: min_size %s, samples_per_insert %s) while this learner waits "
            "for %d steps (--min-steps) before its first update; give the replay "
            "--min-size >= %d or the learner a smaller --min-steps",
            self.cfg.replay_id, self.env_steps, fields.get("limiter_min_size"),
            fields.get("limiter_samples_per_insert"), self.cfg.min_env_steps,
            self.cfg.min_env_steps)

    # ------------------------------------------------------------------ outputs
    def publish(self) -> int:
        return self.core.publish()

    def checkpoint(self):
        return self.core.checkpoint()

    def evaluate(self, stop: threading.Event | None = None) -> dict | None:
        return self.core.evaluate(stop)

    def summary(self) -> dict:
        return self.core.summary()

    def _on_status_query(self, query: zenoh.Query) -> None:
        fields = status_fields({**self.summary(), "last_eval": self.last_eval,
                                "actors_alive": len(self.actors),
                                "replay_silent_s": round(self.replay_silence.silent_s(), 1)})
        st = Status(self.cfg.run, "learner", "learner", time.time(), fields)
        query.reply(keys.status(self.cfg.run, "learner", "learner"), st.encode())
