"""The SLAC learner without a transport: the schedule, its counters, evaluation, checkpoints.

    learner = SlacLearner(cfg, agent_cfg, batches=next_batch, publisher=pub)
    while learner.step(stop):      # one scheduled step: a collection wait, a pre-training
        ...                        # update, or one SLAC iteration (then publish, checkpoint,
    learner.summary()              # evaluate as they fall due)
    learner.close()                # the final checkpoint

Phases, as SLAC (Lee et al. 2020) and the VTT reference:
1. `collect`: wait until `env_steps` (what the replay has inserted, told through
   `observe_replay_steps`) reaches `min_env_steps`; the actors act at random meanwhile;
2. `pretrain`: `pretrain_updates` model steps (each followed by an alignment step); then the
   first weights are published;
3. `slac`: per iteration one model step, one SAC step, one alignment step
   (`SlacAgent.iteration`), until the budget: `env_steps`, `max_updates` iterations, or the
   `deadline` (a `time.monotonic()` value); then the weights are published once more, the
   final evaluation runs, and the phase is `done`.

Batches come from `batches(kind, stop)` (kind "model", "sac" or "misaligned", as
`vtt.config.iteration_batches` names them; None when stopped first): a replay client's
prefetchers in the learner service, any iterator in a test. Weights go to `publisher`
(`.version`, the newest version it ever announced; `.publish(version, learner_step,
numpy_weights)`) every `publish_every` iterations; a checkpoint is written every
`checkpoint_every` iterations; every `eval_every_steps` env steps a deterministic evaluation
of the weights of that moment starts in a process of its own (`vtt.learning.eval_worker`,
with envs of its own: `vtt.learning.evaluation`) while the iterations go on; when its answer
comes in, it is a row of `eval.csv` and `eval.png` under the env steps, learner step and
weights version it was started at, and the best one so far is written to `best.pt` beside
`latest.pt` (the learner's state as it was when that evaluation started), with the videos of
its first `video_episodes` episodes and, with `tensorboard`, its events
(`vtt.learning.events.EvalMedia`); one evaluation runs at a time, and the next falls due at the
first env-step mark past the one it was started at; `evaluate()` starts one and waits for it
(the final evaluation);
every loss, averaged over `train_log_every` updates, goes to `train.csv` and `train.png` and,
with `tensorboard`, to the run folder's TensorBoard events (`vtt.learning.events`); every
`ALIGNMENT_AUC_EVERY` iterations, with an alignment loss, so does `alignment/auc`: the
alignment head's ROC AUC on that iteration's model batch against its misaligned batch, after
the iteration's steps (`SlacAgent.alignment_auc`; 0.5: the head tells nothing apart). `observer` hears every update,
loss, phase, version, step count and evaluation (the service's Prometheus metrics; default:
nobody).

Counters that survive a resume: `learner_step` (every update of any kind), `iterations`,
`pretrain_done`, `weights_version`, `next_eval_steps`; so do the best evaluation, the worst
model loss after pre-training and the run's wall time (`wall_s`).
"""

from __future__ import annotations

import copy
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from vtt.agent import SlacAgent
from vtt.config import ScheduleConfig, iteration_batches, to_dict
from vtt.learning.checkpoint import (
    better_eval,
    find_latest,
    load_checkpoint,
    save_best,
    save_checkpoint,
    write_json,
)
from vtt.learning.curves import CurveLog, TrainLog
from vtt.learning.eval_worker import EvalWorker, EvalWorkerError
from vtt.learning.events import EvalMedia, RunEvents
from vtt.weights import to_numpy

log = logging.getLogger(__name__)

PHASES = ("collect", "pretrain", "slac", "done")
UPDATE_KINDS = ("model", "sac", "alignment")
ALIGNMENT_AUC_EVERY = 50  # iterations; one no-grad encoder pass over two batches (~1% of them)


class Observer:
    """What a learner tells whoever watches it (the service's metrics); each call a no-op."""

    def phase(self, phase: str) -> None: ...
    def update(self, kind: str, seconds: float) -> None: ...
    def step(self, learner_step: int) -> None: ...
    def losses(self, losses: dict[str, float]) -> None: ...
    def sac(self, alpha: float | None, q: float | None) -> None: ...
    def version(self, version: int) -> None: ...
    def env_steps(self, env_steps: int) -> None: ...
    def evaluation(self, result: dict) -> None: ...


class LatestWeights:
    """A publisher that keeps the newest weights in memory: for a learner whose actors share
    its process (or a test); the learner service publishes over Zenoh instead."""

    def __init__(self) -> None:
        self.version = 0
        self.learner_step = 0
        self.weights: dict | None = None

    def publish(self, version: int, learner_step: int, weights: dict) -> None:
        if version <= self.version:
            raise ValueError(f"weights version must increase: {version} after {self.version}")
        self.version, self.learner_step, self.weights = int(version), int(learner_step), weights


class SlacLearner:
    def __init__(self, cfg: ScheduleConfig, agent_cfg,
                 batches: Callable[[str, threading.Event], dict | None] | None = None,
                 publisher=None, observer: Observer | None = None,
                 record: dict | None = None):
        self.cfg = cfg
        self.agent_cfg = agent_cfg
        self.batches = batches
        self.publisher = publisher
        self.observer = observer or Observer()
        self.record = record if record is not None else asdict(cfg)  # checkpoints' "learner"
        self.kinds = tuple(iteration_batches(agent_cfg))
        self.run_dir = Path(cfg.run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.events = RunEvents(self.run_dir) if cfg.tensorboard else None
        self.media = EvalMedia(self.run_dir, cfg.task, self.events, cfg.video_episodes)
        self.curve = CurveLog(self.run_dir)
        self.train_log = TrainLog(self.run_dir, cfg.train_log_every,
                                  on_row=self.events.train_row if self.events else None)
        self.agent = SlacAgent(agent_cfg)
        self.counters = {"learner_step": 0, "iterations": 0, "pretrain_done": 0,
                         "weights_version": 0, "next_eval_steps": cfg.eval_every_steps}
        self.env_steps = 0  # steps the replay(s) inserted over the run, across restarts
        self._steps_base = 0  # steps counted before the replay's counter last started over
        self._steps_seen: int | None = None  # the replay's last count
        self.replay_steps: int | None = None  # steps resident in the replay, when it says
        self._resumed_steps = 0
        self.last_losses: dict[str, float] = {}
        self.last_eval: dict | None = None
        # the latest evaluation's episodes (`Evaluator.last_episodes`), recordings and env
        # overrides, as its worker answered them
        self.last_eval_answer: dict | None = None
        self.phase = "collect"
        self.checkpoint_failures = 0
        self.t_start = time.monotonic()
        self.wall_before = 0.0  # seconds the run had trained before this resume
        self.stopping = threading.Event()  # set by close(): every wait and evaluation ends
        self._eval_worker: EvalWorker | None = None
        self._eval_started: dict | None = None  # the evaluation in flight: when, and the state
        self.baseline: dict | None = None
        self._eval_step = -1  # learner_step of the last evaluation
        self.best: dict | None = None  # the best evaluation so far, the one in best.pt
        self.worst_model_loss: float | None = None  # max model/total after pre-training
        self.deadline: float | None = None  # time.monotonic() at which the budget ends
        self._over = False
        if cfg.resume:
            self._resume()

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
        self.observer.step(self.counters["learner_step"])  # not 0 until the first update
        self.observer.version(self.counters["weights_version"])
        self.observer.env_steps(self.env_steps)
        log.info("resumed from %s: %s", path, self.counters)

    def close(self, checkpoint: bool = True, logs: bool = True) -> None:
        """Stop every wait; write the last checkpoint and (`logs`) the training log's last
        row and figure."""
        self.stopping.set()
        if checkpoint:
            self.checkpoint()
        if logs:
            try:  # the last updates' row and the figure; a failure must not stop the close
                self.train_log.flush(**self._train_counters())
                self.train_log.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name}) training")
            except Exception as exc:
                log.warning("train log: %r", exc)
        if self.events is not None:
            self.events.close()
        if self._eval_worker is not None:  # an evaluation in flight ends without a row
            self._eval_worker.close()
            self._eval_worker = None
            self._eval_started = None

    # ------------------------------------------------------------------ the schedule
    def run(self, stop: threading.Event | None = None) -> dict:
        """Steps until the run is over; its summary."""
        stop = stop or threading.Event()
        while self.step(stop):
            pass
        return self.summary()

    def step(self, stop: threading.Event) -> bool:
        """One scheduled step; False once the run is over (its budget reached, or stopped)."""
        if self._over:
            return False
        cfg = self.cfg
        if self.phase == "collect":
            fresh = self.counters["learner_step"] == 0  # a resumed learner does not wait again
            if fresh and not self._done(stop) and self.env_steps < cfg.min_env_steps:
                stop.wait(0.2)
                return True
            if self._done(stop):  # a stopped learner reports the phase it stopped in
                return self._end(stop)
            self._set_phase("pretrain")
            return True
        if self.phase == "pretrain":
            if (not self._done(stop) and self.counters["pretrain_done"] < cfg.pretrain_updates
                    and self._pretrain_update(stop)):
                return True
            if self._done(stop):
                return self._end(stop)
            if self.counters["weights_version"] == 0:
                self.publish()
            self._set_phase("slac")
            return True
        if not self._done(stop) and self._iteration(stop):
            return True
        return self._end(stop)

    def _pretrain_update(self, stop: threading.Event) -> bool:
        batch = self._batch("model", stop)
        aligning = "misaligned" in self.kinds
        mis = self._batch("misaligned", stop) if aligning else None
        if batch is None or (aligning and mis is None):
            return False
        losses = self._timed("model", self.agent.update_model, batch, "model")
        if mis is not None:
            losses |= self._timed("alignment", lambda m: self.agent.update_alignment(m, batch),
                                  mis, "alignment")
        self.counters["pretrain_done"] += 1
        self._log_losses(losses)
        return True

    def _iteration(self, stop: threading.Event) -> bool:
        batches = {k: self._batch(k, stop) for k in self.kinds}
        if any(b is None for b in batches.values()):
            return False
        out = self.agent.iteration(batches["model"], batches["sac"], batches.get("misaligned"))
        if "misaligned" in batches and self.counters["iterations"] % ALIGNMENT_AUC_EVERY == 0:
            auc = self.agent.alignment_auc(batches["model"], batches["misaligned"])
            if auc is not None:
                out["alignment/auc"] = auc
        self._record_iteration(out)
        cfg, it = self.cfg, self.counters["iterations"]
        if it % cfg.publish_every == 0:
            self.publish()
        if it % cfg.checkpoint_every == 0:
            self.checkpoint()
        if self._eval_started is not None:
            self._finish_evaluation(self._answer(stop, wait=False))
        if (cfg.eval_every_steps and self.env_steps >= self.counters["next_eval_steps"]
                and self._eval_started is None):
            self._start_evaluation()
        return True

    def _end(self, stop: threading.Event) -> bool:
        """The run is over: the first weights if none went out yet, then, when the budget
        (not a stop) ended it, the last weights and the final evaluation."""
        if self.counters["weights_version"] == 0 and not stop.is_set():
            self.publish()
        if self._eval_started is not None:  # its row, unless the stop cancels it
            self._finish_evaluation(self._answer(stop))
        finished = self.budget_reached()
        if finished and not stop.is_set():
            self.publish()
            if self._eval_step != self.counters["learner_step"]:
                self.evaluate(stop)
        self._set_phase("done" if finished else self.phase)
        self._over = True
        return False

    def _done(self, stop: threading.Event) -> bool:
        return stop.is_set() or self.stopping.is_set() or self.budget_reached()

    def budget_reached(self) -> bool:
        mu = self.cfg.max_updates
        return self.env_steps >= self.cfg.env_steps or (
            mu is not None and self.counters["iterations"] >= mu) or (
            self.deadline is not None and time.monotonic() >= self.deadline)

    def _batch(self, kind: str, stop: threading.Event):
        if self.batches is None:
            raise RuntimeError("this learner has no source of batches")
        return self.batches(kind, stop)

    def _timed(self, kind: str, fn, batch, loss_prefix: str) -> dict:
        t0 = time.perf_counter()
        losses = fn(batch)
        self.observer.update(kind, time.perf_counter() - t0)
        self.counters["learner_step"] += 1
        self.observer.step(self.counters["learner_step"])
        named = {f"{loss_prefix}/{k}": v for k, v in losses.items()}
        self.last_losses.update(named)
        self.observer.losses(named)
        return named

    def _log_losses(self, losses: dict) -> None:
        self.train_log.add(losses, **self._train_counters())

    def _train_counters(self) -> dict:
        return {"env_steps": self.env_steps, "learner_step": self.counters["learner_step"],
                "iterations": self.counters["iterations"], "phase": self.phase,
                "wall_s": self.wall_s, "replay_steps": self.replay_steps}

    def _record_iteration(self, out: dict) -> None:
        kinds = [k for k in UPDATE_KINDS if f"time/{k}_s" in out]
        for kind in kinds:
            self.observer.update(kind, out[f"time/{kind}_s"])
        self.counters["learner_step"] += len(kinds)
        self.counters["iterations"] += 1
        self.observer.step(self.counters["learner_step"])
        losses = {k: v for k, v in out.items() if not k.startswith("time/")}
        self.last_losses.update(losses)
        self.observer.losses(losses)
        if "model/total" in out:  # NaN counts as the worst (a blow-up stays visible)
            v = out["model/total"]
            v = float("inf") if v != v else float(v)
            self.worst_model_loss = v if self.worst_model_loss is None else max(
                self.worst_model_loss, v)
        self.observer.sac(out.get("sac/alpha"), out.get("sac/q"))
        self._log_losses(out)

    def _set_phase(self, phase: str) -> None:
        if phase not in PHASES:
            raise ValueError(f"learner phase {phase!r} not one of {PHASES}")
        if phase != self.phase:  # a row of train.csv holds updates of one phase
            self.train_log.flush(**self._train_counters())
        self.phase = phase
        self.observer.phase(phase)

    def observe_replay_steps(self, count: int, resident: int | None = None) -> None:
        """The replay's count of inserted steps (and of the steps it holds, `resident`);
        `env_steps` keeps increasing when the replay restarts empty (or on resume)."""
        if resident is not None:
            self.replay_steps = int(resident)
        if self._steps_seen is None:  # first answer: a fresh replay starts below the checkpoint
            self._steps_base = self._resumed_steps if count < self._resumed_steps else 0
        elif count < self._steps_seen:
            self._steps_base += self._steps_seen
        self._steps_seen = count
        self.env_steps = max(self.env_steps, self._steps_base + count)
        self.observer.env_steps(self.env_steps)

    # ------------------------------------------------------------------ outputs
    def publish(self) -> int:
        """Publish the actor's weights as the next version; returns it."""
        version = max(self.counters["weights_version"], self.publisher.version) + 1
        self.publisher.publish(version, self.counters["learner_step"],
                               to_numpy(self.agent.actor_weights()))
        self.counters["weights_version"] = version
        self.observer.version(version)
        return version

    def state(self) -> dict:
        state = {
            "agent": self.agent.state_dict(),
            "counters": dict(self.counters),
            "config": to_dict(self.agent_cfg),
            "learner": self.record,
            "env_steps": int(self.env_steps),
            "wall_s": self.wall_s,
        }
        if self.best is not None:
            state["best"] = dict(self.best)
        if self.worst_model_loss is not None:
            state["worst_model_loss_after_pretrain"] = float(self.worst_model_loss)
        return state

    def checkpoint(self) -> Path | None:
        """Write latest.pt (and step_<n>.pt). A write that fails (a full disk) is logged and
        counted, and training goes on: the previous checkpoint stays whole and loadable."""
        return self._write(save_checkpoint, "checkpoint")

    def _write(self, save, what: str, state: dict | None = None) -> Path | None:
        try:
            return save(self.ckpt_dir, self.state() if state is None else state)
        except OSError as exc:
            self.checkpoint_failures += 1
            log.error("%s to %s failed (%s); the previous one stays loadable, %d failed so "
                      "far", what, self.ckpt_dir, exc, self.checkpoint_failures)
            return None

    def evaluate(self, stop: threading.Event | None = None) -> dict | None:
        """Evaluate the current policy and wait for it (a row of eval.csv, best.pt when it is
        the best; an evaluation already in flight gets its row first); None, and no row, when
        `stop` (or this learner's close) interrupts it."""
        if self._eval_started is not None:
            self._finish_evaluation(self._answer(stop))
        if _AnyEvent(stop, self.stopping).is_set():
            return None
        self._start_evaluation()
        return self._finish_evaluation(self._answer(stop))

    def _answer(self, stop: threading.Event | None, wait: bool = True):
        """The evaluation worker's answer (waiting for it, cancelling it once `stop` or this
        learner's close is set; else None while it runs). A worker that fails while the
        learner stops (its envs killed by the same signal, say) counts as cancelled."""
        stopping = _AnyEvent(stop, self.stopping)
        try:
            return self._eval_worker.wait(stopping) if wait else self._eval_worker.poll()
        except EvalWorkerError as exc:
            if not stopping.is_set():
                raise
            log.info("evaluation ended by the stop (%s): no row", str(exc).splitlines()[0])
            return self._eval_started, None

    def _start_evaluation(self) -> None:
        """The current weights to the evaluation worker (started on first use), with what the
        row and best.pt will need of this moment; the random baseline first, once per run."""
        if self._eval_worker is None:
            self._eval_worker = EvalWorker(
                self.cfg.task, self.agent_cfg, episodes=self.cfg.eval_episodes,
                seed=self.cfg.eval_seed, env_overrides=self.cfg.env_overrides,
                workers=self.cfg.eval_workers, record=self.media.record)
        if self.baseline is None:
            self.baseline = self._saved_baseline()
        self._eval_started = {"env_steps": int(self.env_steps),
                              "learner_step": int(self.counters["learner_step"]),
                              "weights_version": int(self.counters["weights_version"]),
                              "wall_s": round(self.wall_s, 2),
                              "state": copy.deepcopy(self.state())}
        self._eval_worker.submit({"learner_step": self._eval_started["learner_step"]},
                                 self.agent.actor_weights(), random=self.baseline is None)

    def _finish_evaluation(self, done) -> dict | None:
        """The answer of the evaluation in flight (`done`: the worker's (tag, answer), None
        while it runs): its row, figures, media and best.pt; None while it runs or when it was
        cancelled (no row: the evaluation is owed still)."""
        if done is None:
            return None
        started, self._eval_started = self._eval_started, None
        _tag, answer = done
        if answer is None:
            log.info("evaluation interrupted by the stop: no row")
            return None
        result = answer["result"]
        self.last_eval_answer = {k: answer[k] for k in ("episodes", "recordings",
                                                       "env_overrides")}
        if answer["random"] is not None:
            self.baseline = self._write_baseline(answer["random"])
        self.last_eval = result
        self._eval_step = started["learner_step"]
        self.observer.evaluation(result)
        self.curve.append({
            "env_steps": started["env_steps"],
            "learner_step": started["learner_step"],
            "weights_version": started["weights_version"],
            "success_rate": result["success_rate"],
            "mean_return": result["mean_return"],
            "episodes": result["episodes"],
            "wall_s": started["wall_s"],
        })
        self.curve.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name})", self.baseline)
        try:  # videos and events must not stop the training
            timing = self.media.write(result, answer["recordings"], self.agent,
                                      started["env_steps"])
            log.info("evaluation media: %s", {k: round(v, 3) for k, v in timing.items()})
        except Exception as exc:
            log.warning("evaluation videos and events: %r", exc)
        self.train_log.plot(f"{self.cfg.task} ({self.agent_cfg.fusion.name}) training")
        if better_eval(result, self.best):
            self.best = {"success_rate": float(result["success_rate"]),
                         "mean_return": float(result["mean_return"]),
                         "env_steps": started["env_steps"],
                         "learner_step": started["learner_step"]}
            state = started["state"] | {"best": dict(self.best)}
            self._write(save_best, "best checkpoint", state)
        every = self.cfg.eval_every_steps
        while every and self.counters["next_eval_steps"] <= started["env_steps"]:
            self.counters["next_eval_steps"] += every
        return result

    def _baseline_key(self) -> dict:
        return {"task": self.cfg.task, "episodes": self.cfg.eval_episodes,
                "seed": self.cfg.eval_seed}

    def _saved_baseline(self) -> dict | None:
        """The run folder's random-policy figures on the evaluation episodes
        (`baseline.json`, drawn on the learning curve), None if it has none for them."""
        path = self.curve.run_dir / "baseline.json"
        if path.exists():
            saved = json.loads(path.read_text())
            if all(saved.get(k) == v for k, v in self._baseline_key().items()):
                return saved
        return None

    def _write_baseline(self, result: dict) -> dict:
        saved = {**self._baseline_key(), "policy": "uniform random",
                 "success_rate": result["success_rate"], "mean_return": result["mean_return"]}
        write_json(self.curve.run_dir / "baseline.json", saved)
        return saved

    @property
    def wall_s(self) -> float:
        """The run's seconds so far: earlier segments (to their last checkpoint) plus this one."""
        return self.wall_before + time.monotonic() - self.t_start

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
            "checkpoint_failures": self.checkpoint_failures,
        }


class _AnyEvent:
    """Is-set view of two events (either may be None): what the evaluation checks."""

    def __init__(self, a: threading.Event | None, b: threading.Event | None):
        self.events = [e for e in (a, b) if e is not None]

    def is_set(self) -> bool:
        return any(e.is_set() for e in self.events)
