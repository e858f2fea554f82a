"""The actor's Prometheus metrics, which are also the observer of its core: steps, episodes,
inference, weights, refusals, the guard's score and stops, the outbox."""

from __future__ import annotations

import time

from proto.errors import REASONS
from proto.messages import ACK_STATUSES
from services.metrics import Bound, ServiceMetrics
from vtt.acting import ActorObserver
from vtt.guard import STOP_REASONS

SCORE_BUCKETS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


class ActorMetrics(ActorObserver):
    """The actor's metrics, every one labelled with its `actor_id` (and `task` where it
    describes episodes); the labelled counters start at 0 for every known value. As the
    core's observer it counts steps, episodes, inference and weight loads."""

    def __init__(self, m: ServiceMetrics, task: str, actor_id: str, service):
        self._service = service
        self._t_rate: float | None = None  # the env-step rate's interval start
        self._steps_rate = 0
        a = {"actor_id": actor_id}
        t = {**a, "task": task}
        at = ["actor_id", "task"]
        self.steps = m.counter("env_steps", "env steps taken", at).labels(**t)
        self.episodes = m.counter("episodes", "episodes finished", at).labels(**t)
        self.successes = m.counter("episode_successes", "episodes ended in success",
                                   at).labels(**t)
        self.ep_return = m.gauge("episode_return", None, "mean return of the last 20 episodes",
                                 at).labels(**t)
        self.success = m.gauge("episode_success", "ratio", "success rate of the last 20 episodes",
                               at).labels(**t)
        ids = ["actor_id"]
        self.rate = m.gauge("env_steps", "per_second", "env steps per second (last interval)",
                            ids).labels(**a)
        self._inference = m.histogram("inference", "seconds", "batched policy step over E envs",
                                     ids).labels(**a)
        self.outbox = m.gauge("outbox", "chunks", "chunks waiting for an ack", ids).labels(**a)
        self.sent = m.counter("chunks_sent", "chunks published (first sends)", ids).labels(**a)
        self.resends = m.counter("resends", "chunks published again after an ack timeout",
                                 ids).labels(**a)
        self.acks = Bound(m.counter("acks", "acks received, by status", ["actor_id", "status"],
                                    known={"actor_id": [actor_id], "status": ACK_STATUSES}), **a)
        self.rejects = Bound(m.counter(
            "rejected", "chunks or messages refused, by reason", ["actor_id", "reason"],
            known={"actor_id": [actor_id], "reason": REASONS}), **a)
        self.blocked = m.counter("backpressure_seconds", "seconds stepping paused, outbox full",
                                 ids).labels(**a)
        self.version = m.gauge("policy", "version", "weights version acting now", ids).labels(**a)
        self.lag = m.gauge("policy_lag", "version", "newest announced version minus acting one",
                           ids).labels(**a)
        self._weights = m.counter("weights_received", "weight versions loaded", ids).labels(**a)
        self._misalignment = m.histogram(
            "misalignment", "ratio", "smoothed vision-touch misalignment score per env step "
            "(vtt/guard.py; none for fusions without an alignment head)", ids,
            buckets=SCORE_BUCKETS).labels(**a)
        self._guard_stops = Bound(m.counter(
            "guard_stops", "episodes the vision-touch guard ended (hold)", ["actor_id", "reason"],
            known={"actor_id": [actor_id], "reason": list(STOP_REASONS)}), **a)

    # ActorObserver: what the core reports
    def step(self) -> None:
        self.steps.inc()

    def episode(self, episode_return: float, success: bool, mean_return: float,
                mean_success: float) -> None:
        self.episodes.inc()
        if success:
            self.successes.inc()
        self.ep_return.set(mean_return)
        self.success.set(mean_success)

    def inference(self, seconds: float) -> None:
        self._inference.observe(seconds)

    def weights(self, version: int) -> None:
        self._weights.inc()
        self.version.set(version)
        self.lag.set(max(0, self._service.announced - version))

    def rejected(self, reason: str) -> None:
        self._service._count_reject(reason)

    def misalignment(self, smoothed: list[float]) -> None:
        for score in smoothed:
            self._misalignment.observe(score)

    def guard_stop(self, reason: str) -> None:
        self._guard_stops.labels(reason=reason).inc()

    def tick(self, steps: int) -> None:
        now = time.monotonic()
        if self._t_rate is None:
            self._t_rate, self._steps_rate = now, steps
        elif now - self._t_rate >= 2.0:
            self.rate.set((steps - self._steps_rate) / (now - self._t_rate))
            self._t_rate, self._steps_rate = now, steps
        self.outbox.set(len(self._service.outbox))
