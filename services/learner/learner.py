"""The learner role: wait for data, pre-train the model, run the SLAC schedule, publish weights.

    learner = Learner(session, LearnerConfig(run="r1", task="reach", run_dir="runs/x"), agent_cfg)
    learner.start()                 # replay client, prefetchers, weights publisher, liveliness
    summary = learner.run(stop_event)
    learner.close()                 # final checkpoint

Phases, as SLAC (Lee et al. 2020) and the VTT reference:
1. initial collection: wait until the replay has inserted `min_env_steps` steps (the actors
   act at random until the first weights arrive);
2. model pre-training: `pretrain_updates` model steps (each followed by an alignment step);
   then the first weights are published;
3. the SLAC schedule: per iteration one model step, one SAC step, one alignment step
   (`SlacAgent.iteration`), until the replay has inserted `env_steps` steps (or
   `max_updates` iterations). The updates-per-env-step ratio is held by the replay's rate
   limiter (`samples_per_insert`, see `services.builder.samples_per_insert`).

Batches come from `Prefetcher`s (background threads, `prefetch_depth` requests in flight per
batch kind), so an update never waits on the network when data is ready. Weights go out
every `publish_every` iterations (version +1 each time), a checkpoint is written every
`checkpoint_every` iterations and at shutdown, and every `eval_every_steps` env steps a
deterministic evaluation runs in a separate env; its results go to `eval.csv` and `eval.png`
in the run folder; every loss, averaged over `train_log_every` updates, goes to `train.csv`
and `train.png` (`services.learner.train_log`). `stop` (SIGINT/SIGTERM in `vtt learner`)
ends the loop after the current update; `close()` then checkpoints.

Counters that survive a resume: `learner_step` (every update of any kind), `iterations`,
`pretrain_done`, `weights_version`, `next_eval_steps`; so do the best evaluation so far, the
worst model loss after pre-training and the run's wall time (`wall_s`: the seconds of every
earlier segment up to its last checkpoint, plus this one's; eval.csv's `wall_s` column).

Best checkpoint: after every evaluation that beats the best so far (`checkpoint.better_eval`:
higher success, then higher return, then the later one) the state just evaluated is written
to `checkpoints/best.pt` beside `latest.pt`. `deadline` (a `time.monotonic()` value, set by
`vtt local --minutes`) ends the run like a reached budget: the final evaluation still runs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import zenoh

from proto import keys
from proto.messages import Status
from services.learner.checkpoint import (
    better_eval,
    find_latest,
    load_checkpoint,
    save_best,
    save_checkpoint,
)
from services.learner.curves import CurveLog
from services.learner.train_log import TrainLog
from services.learner.weights_pub import WeightsPublisher
from services.metrics import ServiceMetrics
from services.progress import PeerLog, Silence, status_fields
from vtt.config import iteration_batches

log = logging.getLogger(__name__)

UPDATE_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


@dataclass
class LearnerConfig:
    run: str = "default"
    task: str = "reach"  # the evaluation env's task (actors choose their own)
    run_dir: str = "runs/default"  # checkpoints/, eval.csv, eval.png, config.json
    replay_id: str = "replay"
    min_env_steps: int = 1000  # initial collection before any update
    pretrain_updates: int = 100  # model (+ alignment) steps before the SLAC schedule
    env_steps: int = 20_000  # budget: stop once the replay has inserted this many steps
    max_updates: int | None = None  # or after this many SLAC iterations
    publish_every: int = 10  # iterations between weight publications
    checkpoint_every: int = 200  # iterations between checkpoints
    train_log_every: int = 20  # updates averaged into one row of train.csv
    eval_every_steps: int = 2000  # env steps between evaluations (0: only at the end)
    eval_episodes: int = 5
    eval_seed: int = 10_000
    eval_workers: int = 2  # evaluation envs in worker processes, stepped in parallel
    prefetch_depth: int = 2  # sample requests in flight per batch kind
    sample_timeout_s: float = 2.0  # the replay may hold a request this long (rate limiter)
    transfer_slack_s: float = 5.0  # on top of that, for the batch's transfer
    status_every_s: float = 1.0  # how often the replay's step count is read
    replay_silence_s: float = 30.0  # warn when the replay has not answered for this long
    resume: bool = False  # continue from run_dir/checkpoints/latest.pt
    env_overrides: dict = field(default_factory=dict)  # the eval env's options (--env-set)

    def __post_init__(self) -> None:
        keys.check_id(self.run, "run")
        for name in ("publish_every", "checkpoint_every", "eval_episodes", "prefetch_depth",
                     "eval_workers", "train_log_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LearnerConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("min_env_steps", "pretrain_updates", "env_steps", "eval_every_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"LearnerConfig.{name} must be >= 0, got {getattr(self, name)}")


PHASES = ("collect", "pretrain", "slac", "done")
UPDATE_KINDS = ("model", "sac", "alignment")


class _Metrics:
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
        self.version = m.gauge("weights", "version", "last weights version published")
        self.step = m.gauge("step", None, "updates of any kind so far (kept across --resume)")
        self.env_steps = m.gauge("env", "steps", "steps the replay has inserted")
        self.eval_success = m.gauge("eval_success", "ratio", "success rate of the last eval")
        self.eval_return = m.gauge("eval_return", None, "mean return of the last eval")
        self.phase = m.gauge("phase", None, "1 for the learner's current phase, 0 for the others",
                             ["phase"])
        self.set_phase("collect")
        self.collect_blocked = m.gauge(
            "collect_blocked", None,
            "1 while the replay's rate limiter holds inserts before the initial collection ends")

    def set_phase(self, phase: str) -> None:
        if phase not in PHASES:
            raise ValueError(f"learner phase {phase!r} not one of {PHASES}")
        for p in PHASES:
            self.phase.labels(phase=p).set(int(p == phase))


class Learner:
    def __init__(self, session: zenoh.Session, cfg: LearnerConfig, agent_cfg,
                 metrics: ServiceMetrics | None = None):
        from vtt.agent import SlacAgent

        self.session = session
        self.cfg = cfg
        self.agent_cfg = agent_cfg
        self.metrics = metrics or ServiceMetrics("learner")
        self.m = _Metrics(self.metrics)
        self.run_dir = Path(cfg.run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.curve = CurveLog(self.run_dir)
        self.train_log = TrainLog(self.run_dir, cfg.train_log_every)
        self.agent = SlacAgent(agent_cfg)
        self.counters = {"learner_step": 0, "iterations": 0, "pretrain_done": 0,
                         "weights_version": 0, "next_eval_steps": cfg.eval_every_steps}
        self.env_steps = 0  # steps the replay(s) inserted over the run, across restarts
        self._steps_base = 0  # steps counted before the replay's counter last started over
        self._steps_seen: int | None = None  # the replay's last count
        self._resumed_steps = 0
        self.collect_blocked = False  # the replay holds inserts below min_env_steps (deadlock)
        self._blocked_logged_at: float | None = None
        self.last_losses: dict[str, float] = {}
        self.last_eval: dict | None = None
        self.phase = "collect"
        self.t_start = time.monotonic()
        self.wall_before = 0.0  # seconds the run had trained before this resume
        self._stop = threading.Event()
        self._entities: list = []
        self._prefetch: dict = {}
        self._evaluator = None
        self.baseline: dict | None = None
        self._eval_step = -1  # learner_step of the last evaluation
        self.best: dict | None = None  # the best evaluation so far, the one in best.pt
        self.worst_model_loss: float | None = None  # max model/total after pre-training
        self.deadline: float | None = None  # time.monotonic() at which the budget ends
        self.actors = PeerLog("actor", log)  # actors' liveliness: joins and leaves are logged
        self.replay_silence = Silence(
            f"answer from replay {cfg.replay_id!r}", cfg.replay_silence_s, log,
            hint=f"is `vtt replay --run {cfg.run} --id {cfg.replay_id}` running and reachable "
                 "from here (--connect)?")
        self.started = False
        self.closed = False
        if cfg.resume:
            self._resume()

    # ------------------------------------------------------------------ lifecycle
    def _resume(self) -> None:
        path = find_latest(self.ckpt_dir)
        if path is None:
            log.warning("--resume: no checkpoint in %s, starting fresh", self.ckpt_dir)
            return
        state = load_checkpoint(path, map_location=str(self.agent.device))
        self.agent.load_state_dict(state["agent"])
        self.counters.update({k: int(v) for k, v in state["counters"].items()
                              if k in self.counters})
        self._resumed_steps = int(state.get("env_steps", 0))
        self.best = state.get("best")
        worst = state.get("worst_model_loss_after_pretrain")
        self.worst_model_loss = None if worst is None else float(worst)
        self.wall_before = float(state.get("wall_s", 0.0))
        self.env_steps = self._resumed_steps
        self.m.step.set(self.counters["learner_step"])  # not 0 until the first update
        self.m.version.set(self.counters["weights_version"])
        self.m.env_steps.set(self.env_steps)
        log.info("resumed from %s: %s", path, self.counters)

    def start(self) -> Learner:
        if self.started:
            return self
        from services.replay.client import Prefetcher, ReplayClient

        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.client = ReplayClient(self.session, self.cfg.run, slack_s=self.cfg.transfer_slack_s)
        # versions never repeat across restarts: the publisher starts above every version
        # it ever announced from this run folder (recorded before each announce)
        self.publisher = WeightsPublisher(self.session, self.cfg.run,
                                          state_path=self.run_dir / "weights_version.json").start()
        self.publisher.floor(self.counters["weights_version"])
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
        for p in self._prefetch.values():
            p._stop.set()
        if checkpoint and self.started:
            self.checkpoint()
        if self.started:
            try:  # the last updates' row and the figure; a failure must not stop the close
                self.train_log.flush(**self._train_counters())
                self.train_log.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name}) training")
            except Exception as exc:
                log.warning("train log: %r", exc)
        for p in self._prefetch.values():
            p.close()
        if self.started:
            self.publisher.close()
        for e in self._entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        if self._evaluator is not None:
            self._evaluator.close()

    # ------------------------------------------------------------------ the schedule
    def run(self, stop: threading.Event | None = None) -> dict:
        if not self.started:
            self.start()
        stop = stop or threading.Event()
        cfg = self.cfg
        self._set_phase("collect")
        fresh = self.counters["learner_step"] == 0  # a resumed learner does not wait again
        while fresh and not self._done(stop) and self.env_steps < cfg.min_env_steps:
            stop.wait(0.2)
        if not self._done(stop):  # a stopped learner reports the phase it stopped in
            self._set_phase("pretrain")
        while not self._done(stop) and self.counters["pretrain_done"] < cfg.pretrain_updates:
            batch = self._batch("model", stop)
            mis = self._batch("misaligned", stop) if "misaligned" in self._prefetch else None
            if batch is None or (mis is None and "misaligned" in self._prefetch):
                break
            losses = self._timed("model", self.agent.update_model, batch, "model")
            if mis is not None:
                losses |= self._timed("alignment", self.agent.update_alignment, mis,
                                      "alignment")
            self.counters["pretrain_done"] += 1
            self._log_losses(losses)
        if self.counters["weights_version"] == 0 and not stop.is_set():
            self.publish()
        if not self._done(stop):
            self._set_phase("slac")
        while not self._done(stop):
            batches = {k: self._batch(k, stop) for k in self._prefetch}
            if any(b is None for b in batches.values()):
                break
            out = self.agent.iteration(batches["model"], batches["sac"],
                                       batches.get("misaligned"))
            self._record_iteration(out)
            it = self.counters["iterations"]
            if it % cfg.publish_every == 0:
                self.publish()
            if it % cfg.checkpoint_every == 0:
                self.checkpoint()
            if (cfg.eval_every_steps and self.env_steps >= self.counters["next_eval_steps"]
                    and self.evaluate(stop) is not None):  # an interrupted one is owed still
                while self.counters["next_eval_steps"] <= self.env_steps:
                    self.counters["next_eval_steps"] += cfg.eval_every_steps
        finished = self._budget_reached()
        if finished and not stop.is_set():
            self.publish()
            if self._eval_step != self.counters["learner_step"]:
                self.evaluate(stop)
        self._set_phase("done" if finished else self.phase)
        return self.summary()

    def _done(self, stop: threading.Event) -> bool:
        return stop.is_set() or self._stop.is_set() or self._budget_reached()

    def _budget_reached(self) -> bool:
        mu = self.cfg.max_updates
        return self.env_steps >= self.cfg.env_steps or (
            mu is not None and self.counters["iterations"] >= mu) or (
            self.deadline is not None and time.monotonic() >= self.deadline)

    def _batch(self, kind: str, stop: threading.Event):
        """The next prefetched batch of `kind`; None when stopped first."""
        t0 = time.perf_counter()
        while not (stop.is_set() or self._stop.is_set()):
            if self.phase == "slac" and self._budget_reached():
                return None
            try:
                batch = self._prefetch[kind].get(timeout=0.25)
            except queue.Empty:
                continue
            self.m.wait_s.labels(kind=kind).observe(time.perf_counter() - t0)
            return batch
        return None

    def _timed(self, kind: str, fn, batch, loss_prefix: str) -> dict:
        t0 = time.perf_counter()
        losses = fn(batch)
        self.m.update_s.labels(kind=kind).observe(time.perf_counter() - t0)
        self.m.updates.labels(kind=kind).inc()
        self.counters["learner_step"] += 1
        self.m.step.set(self.counters["learner_step"])
        named = {f"{loss_prefix}/{k}": v for k, v in losses.items()}
        for k, v in named.items():
            self.last_losses[k] = v
            self.m.loss.labels(term=k).set(v)
        return named

    def _log_losses(self, losses: dict) -> None:
        self.train_log.add(losses, **self._train_counters())

    def _train_counters(self) -> dict:
        return {"env_steps": self.env_steps, "learner_step": self.counters["learner_step"],
                "iterations": self.counters["iterations"], "phase": self.phase,
                "wall_s": self.wall_s}

    def _record_iteration(self, out: dict) -> None:
        kinds = [k for k in ("model", "sac", "alignment") if f"time/{k}_s" in out]
        for kind in kinds:
            self.m.update_s.labels(kind=kind).observe(out[f"time/{kind}_s"])
            self.m.updates.labels(kind=kind).inc()
        self.counters["learner_step"] += len(kinds)
        self.counters["iterations"] += 1
        self.m.step.set(self.counters["learner_step"])
        for k, v in out.items():
            if k.startswith("time/"):
                continue
            self.last_losses[k] = v
            self.m.loss.labels(term=k).set(v)
        if "model/total" in out:  # NaN counts as the worst (a blow-up stays visible)
            v = out["model/total"]
            v = float("inf") if v != v else float(v)
            self.worst_model_loss = v if self.worst_model_loss is None else max(
                self.worst_model_loss, v)
        if "sac/alpha" in out:
            self.m.alpha.set(out["sac/alpha"])
        if "sac/q" in out:
            self.m.q.set(out["sac/q"])
        self._log_losses(out)

    def _set_phase(self, phase: str) -> None:
        if phase != self.phase:  # a row of train.csv holds updates of one phase
            self.train_log.flush(**self._train_counters())
        self.phase = phase
        self.m.set_phase(phase)

    def _status_loop(self) -> None:
        while not self._stop.is_set():
            try:
                fields = self.client.status(self.cfg.replay_id, timeout=2.0)
                self.replay_silence.heard()
                self._count_steps(int(fields["steps_inserted"]))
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

    def _count_steps(self, count: int) -> None:
        """Keep `env_steps` increasing when the replay restarts empty (or on resume)."""
        if self._steps_seen is None:  # first answer: a fresh replay starts below the checkpoint
            self._steps_base = self._resumed_steps if count < self._resumed_steps else 0
        elif count < self._steps_seen:
            self._steps_base += self._steps_seen
        self._steps_seen = count
        self.env_steps = max(self.env_steps, self._steps_base + count)
        self.m.env_steps.set(self.env_steps)

    # ------------------------------------------------------------------ outputs
    def publish(self) -> int:
        """Publish the actor's weights as the next version; returns it."""
        from vtt.weights import to_numpy

        version = max(self.counters["weights_version"], self.publisher.version) + 1
        self.publisher.publish(version, self.counters["learner_step"],
                               to_numpy(self.agent.actor_weights()))
        self.counters["weights_version"] = version
        self.m.version.set(version)
        return version

    def _state(self) -> dict:
        from vtt.config import to_dict

        state = {
            "agent": self.agent.state_dict(),
            "counters": dict(self.counters),
            "config": to_dict(self.agent_cfg),
            "learner": asdict(self.cfg),
            "env_steps": int(self.env_steps),
            "wall_s": self.wall_s,
        }
        if self.best is not None:
            state["best"] = dict(self.best)
        if self.worst_model_loss is not None:
            state["worst_model_loss_after_pretrain"] = float(self.worst_model_loss)
        return state

    def checkpoint(self) -> Path:
        return save_checkpoint(self.ckpt_dir, self._state())

    def evaluate(self, stop: threading.Event | None = None) -> dict | None:
        """Evaluate the current policy (a row of eval.csv, best.pt when it is the best);
        None, and no row, when `stop` (or this learner's close) interrupts it."""
        from services.learner.evaluation import EvaluationStopped, Evaluator

        stop = _AnyEvent(stop, self._stop)
        if stop.is_set():
            return None
        if self._evaluator is None:
            self._evaluator = Evaluator(self.cfg.task, self.agent_cfg, self.cfg.eval_episodes,
                                        self.cfg.eval_seed, env_overrides=self.cfg.env_overrides,
                                        workers=self.cfg.eval_workers)
        try:
            if self.baseline is None:
                self.baseline = self._random_baseline(stop)
            result = self._evaluator.evaluate(self.agent.actor_weights(), stop=stop)
        except EvaluationStopped:
            log.info("evaluation interrupted by the stop: no row")
            return None
        self.last_eval = result
        self._eval_step = self.counters["learner_step"]
        self.m.eval_success.set(result["success_rate"])
        self.m.eval_return.set(result["mean_return"])
        self.curve.append({
            "env_steps": self.env_steps,
            "learner_step": self.counters["learner_step"],
            "weights_version": self.counters["weights_version"],
            "success_rate": result["success_rate"],
            "mean_return": result["mean_return"],
            "episodes": result["episodes"],
            "wall_s": round(self.wall_s, 2),
        })
        self.curve.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name})", self.baseline)
        self.train_log.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name}) training")
        if better_eval(result, self.best):
            self.best = {"success_rate": float(result["success_rate"]),
                         "mean_return": float(result["mean_return"]),
                         "env_steps": int(self.env_steps),
                         "learner_step": int(self.counters["learner_step"])}
            save_best(self.ckpt_dir, self._state())
        return result

    def _random_baseline(self, stop=None) -> dict:
        """Random-policy success and return on the evaluation episodes, computed once per run
        folder (`baseline.json`) and drawn on the learning curve."""
        path = self.curve.run_dir / "baseline.json"
        key = {"task": self.cfg.task, "episodes": self.cfg.eval_episodes,
               "seed": self.cfg.eval_seed}
        if path.exists():
            saved = json.loads(path.read_text())
            if all(saved.get(k) == v for k, v in key.items()):
                return saved
        result = self._evaluator.evaluate_random(stop=stop)
        saved = {**key, "policy": "uniform random",
                 "success_rate": result["success_rate"], "mean_return": result["mean_return"]}
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(saved, indent=1))
        tmp.replace(path)
        return saved

    @property
    def wall_s(self) -> float:
        """The run's seconds so far: earlier segments (to their last checkpoint) plus this one."""
        return self.wall_before + time.monotonic() - self.t_start

    def _on_status_query(self, query: zenoh.Query) -> None:
        fields = status_fields({**self.summary(), "last_eval": self.last_eval,
                                "actors_alive": len(self.actors)})
        st = Status(self.cfg.run, "learner", "learner", time.time(), fields)
        query.reply(keys.status(self.cfg.run, "learner", "learner"), st.encode())

    def summary(self) -> dict:
        return {
            "phase": self.phase,
            "env_steps": self.env_steps,
            "updates": self.counters["learner_step"],
            "iterations": self.counters["iterations"],
            "pretrain_updates": self.counters["pretrain_done"],
            "weights_version": self.counters["weights_version"],
            "eval_success": None if self.last_eval is None else self.last_eval["success_rate"],
            "eval_return": None if self.last_eval is None else self.last_eval["mean_return"],
            "losses": dict(self.last_losses),
            "best_eval": None if self.best is None else dict(self.best),
            "worst_model_loss_after_pretrain": self.worst_model_loss,
        }


class _AnyEvent:
    """Is-set view of two events (either may be None): what the evaluation checks."""

    def __init__(self, a: threading.Event | None, b: threading.Event | None):
        self.events = [e for e in (a, b) if e is not None]

    def is_set(self) -> bool:
        return any(e.is_set() for e in self.events)
