"""The actor service: the library's actor core (`vtt.acting.ActorCore`: E envs of one task,
the latest weights, chunks of K steps) over Zenoh.

    actor = Actor(session, ActorConfig(run="r1", actor_id="a0", task="reach", num_envs=2),
                  agent_cfg)
    actor.start()                       # ack + announce subscribers, liveliness, weight puller
    actor.run(stop_event, max_steps=1000)
    actor.close()

The core steps the envs in the calling thread and hands every chunk to this service, which
puts it into the bounded `Outbox` before it is published; the core's loop blocks while the
outbox is full (backpressure). A resend thread publishes chunks the replay has not
acknowledged within `resend_after_s` (oldest first), which covers a replay restart and a
network cut (Zenoh client sessions reconnect by themselves). A weights thread fetches the
latest weights on start (a get on `weights`) and again on every newer `weights/announce` (and
every `weights_poll_s`, in case an announce was missed) and offers them to the core, which
swaps them in between steps. The random phase and the policy versions chunks carry are the
core's (vtt/acting/core.py).

chunk_seq starts from the wall clock in microseconds, as the core's episode ids do, so a
restarted actor with the same id continues above its old numbers, as the replay's dedupe
requires.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time

import zenoh

from proto import keys
from proto.errors import ProtocolError
from proto.messages import Ack, Status, StepChunk, Weights, WeightsAnnounce
from proto.signing import load_key
from services.actor.config import ActorConfig
from services.actor.metrics import ActorMetrics
from services.actor.outbox import Outbox
from services.metrics import ServiceMetrics
from services.progress import Silence, status_fields
from vtt import envs as sim_envs
from vtt.acting import ActorCore, env_seeds, noise_seed
from vtt.envs.worker import start_envs
from vtt.guard import GuardConfig

log = logging.getLogger(__name__)


def guard_config(cfg: ActorConfig) -> GuardConfig | None:
    """The guard an actor arms: `cfg.guard` "off" (none), a calibration file, or for the
    robot env its config's `guard` section (armed when that names a threshold or a file)."""
    if cfg.guard == "off":
        return None
    if cfg.guard is not None:
        return GuardConfig(calibration=cfg.guard)
    if cfg.env == "robot":
        from services.robot import load_robot_config

        return load_robot_config(cfg.robot_config)[0].guard
    return None


def make_envs(cfg: ActorConfig, session: zenoh.Session | None = None) -> list:
    """The E envs of an actor: sim tasks seeded apart, or the real-robot env (E must be 1)."""
    if cfg.env == "robot":
        if cfg.num_envs != 1:
            raise ValueError("the robot env runs one env per actor (num_envs=1)")
        from services.robot import load_robot_config, make_robot_env  # the robot link only here

        _, zenoh_section = load_robot_config(cfg.robot_config)
        return [make_robot_env(cfg.robot_config, session=None if zenoh_section else session)]
    seeds = env_seeds(cfg.seed, cfg.num_envs, cfg.seed_stream)
    if cfg.env_workers:
        return start_envs(cfg.task, seeds, **cfg.env_overrides)
    return [sim_envs.make(cfg.task, seed=s, **cfg.env_overrides) for s in seeds]


class Actor:
    """See the module docstring."""

    def __init__(
        self,
        session: zenoh.Session,
        cfg: ActorConfig,
        agent_cfg,
        envs: list | None = None,
        metrics: ServiceMetrics | None = None,
    ):
        self.session = session
        self.cfg = cfg
        self.agent_cfg = agent_cfg
        # weights must carry a tag that verifies under the run's key (proto/signing.py)
        self.weights_key = load_key(cfg.weights_key) if cfg.weights_key else None
        self.metrics = metrics or ServiceMetrics("actor")
        self.m = ActorMetrics(self.metrics, cfg.task, cfg.actor_id, self)
        envs = envs if envs is not None else make_envs(cfg, session)
        if len(envs) != cfg.num_envs:
            raise ValueError(f"got {len(envs)} envs for num_envs={cfg.num_envs}")
        self.outbox = Outbox(cfg.outbox_capacity, cfg.resend_after_s)
        self.core = ActorCore(envs, agent_cfg, self, chunk_steps=cfg.chunk_steps,
                              random_steps=cfg.random_steps, explore=cfg.explore,
                              seed=noise_seed(cfg.seed, cfg.seed_stream), observer=self.m,
                              guard=guard_config(cfg))
        self.ack_silence = Silence(
            "acks from the replay", cfg.ack_silence_s, log,
            hint=f"is a replay serving run {cfg.run!r} and reachable from here (--connect)?")
        self._next_seq = time.time_ns() // 1000
        self.announced = 0  # newest version announced
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._entities: list = []
        self.reject_counts: dict[str, int] = {}
        self.started = False

    @property
    def steps(self) -> int:
        """Env steps taken, over all envs."""
        return self.core.steps

    @property
    def version(self) -> int:
        """The weights version acting now (0: none yet)."""
        return self.core.version

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Actor:
        if self.started:
            return self
        s, run, aid = self.session, self.cfg.run, self.cfg.actor_id
        self._entities.append(s.declare_subscriber(keys.acks(run, aid), self._on_ack))
        self._entities.append(s.declare_subscriber(keys.weights_announce(run), self._on_announce))
        self._entities.append(s.liveliness().declare_token(keys.alive(run, "actor", aid)))
        self._entities.append(s.declare_queryable(keys.status(run, "actor", aid),
                                                  self._on_status_query))
        self._publisher = s.declare_publisher(
            keys.chunks(run, aid),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._entities.append(self._publisher)
        for target, name in ((self._resend_loop, "resend"), (self._weights_loop, "weights")):
            t = threading.Thread(target=target, daemon=True, name=f"actor-{aid}-{name}")
            t.start()
            self._threads.append(t)
        self.started = True
        return self

    def close(self, drain_s: float = 0.0) -> None:
        """Stop the threads; with drain_s > 0 first wait that long for outstanding acks."""
        if drain_s > 0:
            self.outbox.wait_empty(drain_s)
        self._stop.set()
        self.core.halt()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=self.cfg.weights_timeout_s + 1)
        for e in reversed(self._entities):
            with contextlib.suppress(Exception):  # the session may be closed already
                e.undeclare()
        self._entities.clear()
        for env in self.core.envs:
            try:
                env.close()
            except Exception as exc:
                log.warning("env close failed: %s", exc)

    def __enter__(self) -> Actor:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the env loop
    def run(self, stop: threading.Event | None = None, max_steps: int | None = None) -> dict:
        """Step the envs until `stop` is set or `max_steps` env steps (over all envs)."""
        if not self.started:
            self.start()
        self.core.run(stop, max_steps)
        return self.summary()

    def add(self, chunk: dict, version: int, stop: threading.Event) -> None:
        """The core's adder: publish a chunk and hold it in the outbox until acked, waiting
        while the outbox is full; once `stop` is set the chunk is held over capacity instead
        (the steps it carries were taken: the shutdown's drain sends them)."""
        first = chunk["first_step"] == 0
        msg = StepChunk(
            run=self.cfg.run,
            actor_id=self.cfg.actor_id,
            episode_id=chunk["episode_id"],
            chunk_seq=self._next_seq,
            first_step=chunk["first_step"],
            policy_version=int(version),
            task=self.cfg.task,
            rgb=chunk["rgb"],
            wrench=chunk["wrench"],
            contact=chunk["contact"].astype(bool),
            action=chunk["action"],
            reward=chunk["reward"],
            terminated=chunk["terminated"],
            truncated=chunk["truncated"],
            rgb0=chunk["reset_rgb"] if first else None,
            wrench0=chunk["reset_wrench"] if first else None,
            contact0=bool(chunk["reset_contact"]) if first else None,
        )
        seq = self._next_seq
        self._next_seq += 1
        payload = msg.encode()
        t0 = time.monotonic()
        if not self.outbox.put(seq, payload, stop, episode=chunk["episode_id"]):
            self.outbox.put(seq, payload, episode=chunk["episode_id"], force=True)
        waited = time.monotonic() - t0
        if waited > 0.01:
            self.m.blocked.inc(waited)
        self._publisher.put(payload)
        self.m.sent.inc()
        self.m.outbox.set(len(self.outbox))

    # ------------------------------------------------------------------ acks and resends
    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = Ack.decode(sample.payload.to_bytes(), self.cfg.limits, run=self.cfg.run)
            if ack.actor_id != self.cfg.actor_id:
                raise ProtocolError("key_mismatch", f"ack for {ack.actor_id!r}")
        except ProtocolError as exc:
            self._count_reject(exc.reason)
            return
        self.m.acks.labels(status=ack.status).inc()
        self.ack_silence.heard()
        if ack.status == "held":  # the replay holds it (rate limiter): no resend meanwhile
            self.outbox.hold(ack.chunk_seq, ack.retry_after or self.cfg.resend_after_s)
            return
        if ack.status != "rejected":
            self.outbox.ack(ack.chunk_seq)
            return
        self._count_reject(ack.reason)
        if ack.reason == "unknown_episode":
            episode = self.outbox.episode_of(ack.chunk_seq)
            if episode is not None and self.outbox.has_earlier(episode, ack.chunk_seq):
                # resent once the earlier chunks of its episode are stored; they go at the
                # resend loop's next tick
                self.outbox.expedite(episode, ack.chunk_seq)
                return
            if episode is not None:
                self.outbox.drop_episode(episode)
            return
        self.outbox.ack(ack.chunk_seq)  # rejected for good: drop it, counted above

    def _count_reject(self, reason: str) -> None:
        self.reject_counts[reason] = self.reject_counts.get(reason, 0) + 1
        self.m.rejects.labels(reason=reason).inc()

    def _resend_loop(self) -> None:
        period = min(0.5, self.cfg.resend_after_s / 4)
        while not self._stop.wait(period):
            waiting = len(self.outbox)
            self.ack_silence.check(waiting > 0, f"{waiting} chunks unacknowledged")
            for _seq, payload in self.outbox.due():
                try:
                    self._publisher.put(payload)
                except Exception as exc:  # the session is closing
                    log.debug("resend failed: %s", exc)
                    return
                self.m.resends.inc()

    # ------------------------------------------------------------------ weights
    def _on_announce(self, sample: zenoh.Sample) -> None:
        try:
            ann = WeightsAnnounce.decode(sample.payload.to_bytes(), self.cfg.limits,
                                         run=self.cfg.run)
            if self.weights_key is not None:
                ann.verify(self.weights_key)
        except ProtocolError as exc:
            self._count_reject(exc.reason)
            return
        if ann.version > self.announced:
            self.announced = ann.version
            self.m.lag.set(max(0, self.announced - self.version))
            self._wake.set()

    def _weights_loop(self) -> None:
        last_fetch = 0.0
        while not self._stop.is_set():
            have = self.core.newest_version
            need = have == 0 or self.announced > have
            if need or time.monotonic() - last_fetch >= self.cfg.weights_poll_s:
                self.fetch_weights()
                last_fetch = time.monotonic()
                have = self.core.newest_version
                if have == 0 or self.announced > have:
                    self._stop.wait(1.0)  # nobody serves weights yet: try again soon
                    continue
            self._wake.wait(self.cfg.weights_poll_s)
            self._wake.clear()

    def fetch_weights(self) -> bool:
        """One get on `weights`; offer the newest valid reply to the core if it is newer than
        what it has. Every reply is read (more than one queryable may answer: a forger's
        among them), each invalid one counted under its reason. True if it kept one."""
        best: Weights | None = None
        try:
            replies = self.session.get(
                keys.weights(self.cfg.run),
                timeout=self.cfg.weights_timeout_s,
                congestion_control=zenoh.CongestionControl.BLOCK,
                # every reply: the default consolidation keeps one per key, which could be a
                # forger's in place of the learner's
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    w = Weights.decode(reply.ok.payload.to_bytes(), self.cfg.limits,
                                       run=self.cfg.run)
                    if self.weights_key is not None:
                        w.verify(self.weights_key)
                except ProtocolError as exc:
                    self._count_reject(exc.reason)
                    continue
                if best is None or w.version > best.version:
                    best = w
        except Exception as exc:  # a closing session, a router away: retried later
            log.debug("weights fetch failed: %s", exc)
        if best is None or best.version <= self.core.newest_version:
            return False
        if self.core.offer(best.version, best.arrays()):
            self.announced = max(self.announced, best.version)
            return True
        return False

    # ------------------------------------------------------------------ reporting
    def _on_status_query(self, query: zenoh.Query) -> None:
        run, aid = self.cfg.run, self.cfg.actor_id
        st = Status(run, "actor", aid, time.time(), status_fields(self.summary()))
        query.reply(keys.status(run, "actor", aid), st.encode())

    def summary(self) -> dict:
        core = self.core.summary()
        return {
            "actor_id": self.cfg.actor_id,
            "env_steps": core["env_steps"],
            "episodes": core["episodes"],
            "successes": core["successes"],
            "touching_share": core["touching_share"],
            "policy_version": core["policy_version"],
            "versions_received": core["versions_received"],
            "policy_lag": max(0, self.announced - self.core.version),
            "outbox": len(self.outbox),
            "resends": self.outbox.resends,
            "acked": self.outbox.acked,
            "return_mean20": core["return_mean20"],
            "success_mean20": core["success_mean20"],
            "rejected": dict(self.reject_counts),
            "guard_stops": core["guard_stops"],
        }
