"""Local launch: replay, learner and one actor with E envs in ONE process, through the same code.

    summary = run_local(LocalConfig(task="reach", env_steps=3000))

All three roles share one in-process Zenoh session (`open_session()` with the default config:
no sockets), so chunks, acks, batches and weights take exactly the paths they take between
processes (encode, Zenoh, decode). Threads: the actor's env loop, the learner's schedule (the
calling thread, so that SIGINT reaches it between updates), the replay's ingest and sample
threads, the learner's prefetchers, and a progress line on stderr every few seconds. One
Prometheus endpoint serves the three registries. The run folder
`runs/<task>-<fusion>-<timestamp>/` holds config.json, checkpoints/ (latest.pt, best.pt),
eval.csv, eval.png, baseline.json and summary.json.

Wall-clock budget: with `minutes`, training ends once that many minutes have passed since
`run_local` began (initial collection and pre-training included; the learner's `deadline`),
or at the env-step budget, whichever comes first; the learner's last evaluation still runs.
Final evaluation: with `final_eval_episodes` > 0 (the command's default with `--minutes`:
100), a completed run then evaluates its best checkpoint (best.pt; latest.pt if none) over
that many deterministic episodes from reset seed `final_eval_seed` on (held out: they must
not overlap the periodic evaluation's seeds), beside the random policy on the same episodes,
and writes `final_eval.json`; its figures become the summary's `final_eval_*` keys (without
it those are the last periodic evaluation's).

Resume: the replay persists its chunks in `<run_dir>/replay/` (a segment log, acked only once
fsynced), so a run stopped by SIGTERM or killed outright continues with `--resume`: the
learner from its latest checkpoint (every `checkpoint_every` iterations and at shutdown),
the replay from every chunk it acked, its rate limiter counting the reloaded steps as
already trained on (no burst of updates on old data). The budget spans the segments: with
`minutes`, the run's wall time at its last checkpoint counts against it. Which folder a run
takes, and whether it may resume there, is `services/local_folder.py`'s.

Memory stays bounded: the replay holds at most `replay_capacity` steps (FIFO eviction of whole
episodes), the actor's outbox at most `outbox_capacity` chunks, every prefetch queue a few
batches; the rate limiter (`updates_per_step`) keeps the actor from outrunning the learner.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from services.actor.actor import ActorConfig
from services.errors import writable_dir
from services.progress import Rate, learner_parts
from vtt.learning.learner import ScheduleConfig

log = logging.getLogger(__name__)

FINAL_EVAL_SEED = 1_000_000  # the final evaluation's first reset seed, for every run seed


@dataclass
class LocalConfig:
    """One `vtt local` run. The role fields take the roles' own defaults (ScheduleConfig,
    ActorConfig) except where local mode's smaller default budget (4,000 env steps against
    the learner's 20,000) wants its own, marked "local:" below."""

    task: str = "reach"
    fusion: str = "vtt"  # vtt | concat | poe | mult
    preset: str = "cpu"
    env_steps: int = 4000  # local: budget, env steps over the run (a smoke run's size)
    num_envs: int = 2  # local: E envs in the actor (2 cores), inference batched across them
    min_env_steps: int = 500  # local: initial random collection before the first update
    pretrain_updates: int = 50  # local: model steps before the SLAC schedule
    updates_per_step: float = 0.05  # SLAC iterations per env step (the replay's rate limiter)
    eval_every_steps: int = 1000  # local: a few evaluations within the 4,000 steps
    eval_episodes: int = ScheduleConfig.eval_episodes
    eval_workers: int = ScheduleConfig.eval_workers  # evaluation envs in worker processes
    publish_every: int = 5  # local: iterations between weight publications
    checkpoint_every: int = 100  # local: iterations between checkpoints
    chunk_steps: int = ActorConfig.chunk_steps
    outbox_capacity: int = 8  # local: chunks; small, so the actor stays close to the learner
    replay_capacity: int | None = None  # steps; default min(env_steps, 100_000)
    run_root: str = "runs"
    run_dir: str | None = None  # default: a new runs/<task>-<fusion>-<timestamp>
    resume: bool = False  # continue the checkpoint in run_dir (or the newest matching run)
    metrics_port: int | None = None  # None: 9100 or the next free port; -1: none; 0: any
    threads: int = 2  # torch intra-op threads (one setting per process)
    device: str = "cpu"
    seed: int = 0
    progress_every_s: float = 5.0
    max_updates: int | None = None
    agent_overrides: dict = field(default_factory=dict)  # e.g. {"sac": {"batch_size": 16}}
    env_overrides: dict = field(default_factory=dict)  # sim env options (--env-set), all envs
    env_workers: bool = ActorConfig.env_workers  # each actor env in a worker process (GIL)
    minutes: float | None = None  # wall-clock budget from the start (None: env_steps only)
    final_eval_episodes: int = 0  # held-out evaluation of the best checkpoint at the end
    final_eval_seed: int = FINAL_EVAL_SEED
    persist_replay: bool = True  # the replay's chunks in <run_dir>/replay/, reloaded on resume

    def __post_init__(self) -> None:
        if self.minutes is not None and not self.minutes > 0:
            raise ValueError(f"minutes must be > 0, got {self.minutes}")
        if self.final_eval_episodes < 0:
            raise ValueError(f"final_eval_episodes must be >= 0, got {self.final_eval_episodes}")
        periodic = range(self.eval_seed, self.eval_seed + self.eval_episodes)
        final = range(self.final_eval_seed, self.final_eval_seed + self.final_eval_episodes)
        if final and periodic and max(periodic.start, final.start) < min(periodic.stop,
                                                                        final.stop):
            raise ValueError(
                f"the final evaluation's seeds {final.start}..{final.stop - 1} overlap the "
                f"periodic evaluation's {periodic.start}..{periodic.stop - 1}; they must be "
                f"held out (choose another final_eval_seed)")

    @property
    def eval_seed(self) -> int:
        """Reset seed of the periodic evaluation's first episode."""
        from services.builder import eval_seed

        return eval_seed(self.seed)


def _progress_line(t0: float, learner, actor, replay, rate: Rate | None = None) -> str:
    """One status line of all three roles; `rate` makes the actor's rate cover the interval
    since its last call (without it, the whole run)."""
    rate = rate or Rate(start=t0)
    parts = learner_parts(
        learner, after_steps=(f"actor {actor.steps:>7d} ({rate(actor.steps):5.1f}/s)",),
        after_version=(f"replay {replay.status_fields()['steps']}",))
    return " | ".join([f"[{time.monotonic() - t0:6.0f}s] {learner.phase:8s}", *parts])


def run_local(cfg: LocalConfig, stop: threading.Event | None = None,
              out=sys.stderr, on_folder: Callable[[Path], object] | None = None) -> dict:
    """Train with all roles in this process; returns the summary (also in summary.json).
    `on_folder(folder)` runs once the run folder is chosen and writable (`vtt local` saves
    its command.toml there)."""
    from services.actor import Actor
    from services.builder import agent_config, replay_pacing, set_torch_threads, write_json
    from services.learner import Learner, LearnerConfig
    from services.local_folder import choose_folder
    from services.metrics import ServiceMetrics, serve_metrics
    from services.replay.server import ReplayConfig, ReplayServer
    from services.transport import open_session
    from vtt.config import to_dict
    from vtt.learning.evaluation import held_out_evaluation

    stop = stop or threading.Event()
    t0 = time.monotonic()
    set_torch_threads(cfg.threads)
    agent_cfg = agent_config(cfg.preset, cfg.fusion, cfg.task, device=cfg.device, seed=cfg.seed,
                             overrides=cfg.agent_overrides)
    folder = choose_folder(cfg, agent_cfg)
    writable_dir(folder, "--run-dir" if cfg.run_dir else "run folder")
    if on_folder is not None:
        on_folder(folder)
    run = "local"
    write_json(folder / "config.json", {"local": asdict(cfg), "agent": to_dict(agent_cfg)})

    registries = {name: ServiceMetrics(name) for name in ("replay", "learner", "actor")}
    http = serve_metrics(cfg.metrics_port, [m.registry for m in registries.values()], "local")
    session = open_session()  # in-process only: no sockets
    capacity = cfg.replay_capacity or min(max(cfg.env_steps, 1000), 100_000)
    pacing = replay_pacing(agent_cfg, cfg.updates_per_step, cfg.min_env_steps,
                           cfg.chunk_steps * cfg.num_envs)
    replay = ReplayServer(session, ReplayConfig(
        run=run, capacity_steps=capacity, action_dim=agent_cfg.action_dim,
        seq_len=agent_cfg.seq_len, **pacing,
        data_dir=str(folder / "replay") if cfg.persist_replay else None,
        seed=cfg.seed), registries["replay"])
    learner = Learner(session, LearnerConfig(
        run=run, task=cfg.task, run_dir=str(folder), min_env_steps=cfg.min_env_steps,
        pretrain_updates=cfg.pretrain_updates, env_steps=cfg.env_steps,
        max_updates=cfg.max_updates, publish_every=cfg.publish_every,
        checkpoint_every=cfg.checkpoint_every, eval_every_steps=cfg.eval_every_steps,
        eval_episodes=cfg.eval_episodes, eval_seed=cfg.eval_seed, resume=cfg.resume,
        eval_workers=cfg.eval_workers,
        env_overrides=dict(cfg.env_overrides)),
        agent_cfg, registries["learner"])
    if cfg.minutes is not None:  # the budget spans resumed segments
        learner.deadline = t0 + 60.0 * cfg.minutes - learner.wall_before
    actor = Actor(session, ActorConfig(
        run=run, actor_id="local-0", task=cfg.task, num_envs=cfg.num_envs, seed=cfg.seed,
        seed_stream=learner.env_steps if cfg.resume else 0, chunk_steps=cfg.chunk_steps,
        outbox_capacity=cfg.outbox_capacity,
        env_overrides=dict(cfg.env_overrides), env_workers=cfg.env_workers), agent_cfg,
        metrics=registries["actor"])
    print(f"vtt local: task={cfg.task} fusion={cfg.fusion} preset={cfg.preset} "
          f"env_steps={cfg.env_steps}"
          + (f" minutes={cfg.minutes:g}" if cfg.minutes is not None else "")
          + f" run_dir={folder}"
          + (f" metrics={http.url}" if http else ""), file=out, flush=True)

    actor_done = threading.Event()
    actor_error: list[BaseException] = []
    halt = threading.Event()  # ends the actor and the progress line; `stop` stays the caller's
    failed = threading.Event()  # the actor failed: the learner stops too

    def actor_main() -> None:
        try:
            actor.run(halt)
        except BaseException as exc:  # surfaced below; the learner is stopped too
            actor_error.append(exc)
            failed.set()
        finally:
            actor_done.set()

    def progress_main() -> None:
        rate = Rate()
        while not halt.wait(cfg.progress_every_s):
            print(_progress_line(t0, learner, actor, replay, rate), file=out, flush=True)

    threads = [threading.Thread(target=actor_main, name="local-actor", daemon=True),
               threading.Thread(target=progress_main, name="local-progress", daemon=True)]
    summary: dict = {}
    learner_stop = _either(stop, failed)
    try:
        replay.start()
        reloaded_steps = replay.store.num_steps
        if cfg.resume:
            print(f"vtt local: resumed at learner step {learner.counters['learner_step']}, "
                  f"env step {learner.env_steps}, {learner.wall_before:.0f}s of the run "
                  f"trained; replay reloaded {reloaded_steps} steps; envs reseeded from "
                  f"stream {actor.cfg.seed_stream}", file=out, flush=True)
        learner.start()
        actor.start()
        for t in threads:
            t.start()
        result = learner.run(learner_stop)
        summary = {
            "task": cfg.task, "fusion": cfg.fusion, "preset": cfg.preset,
            "env_steps": result["env_steps"], "actor_steps": actor.steps,
            "updates": result["updates"], "iterations": result["iterations"],
            "weights_version": result["weights_version"],
            "final_eval_success": result["eval_success"],
            "final_eval_return": result["eval_return"],
            "last_eval_success": result["eval_success"],
            "last_eval_return": result["eval_return"],
            "completed": result["phase"] == "done",
            "best_eval": result["best_eval"],
            "worst_model_loss_after_pretrain": result["worst_model_loss_after_pretrain"],
        }
        if cfg.resume:
            summary["replay_reloaded_steps"] = reloaded_steps
    finally:
        halt.set()
        learner_stop.set()  # ends its watcher
        actor_done.wait(timeout=30)
        actor.close()
        learner.close()  # the final checkpoint
        replay.close()
        if http is not None:
            http.close()
        session.close()
    if actor_error:
        raise RuntimeError(f"the actor failed: {actor_error[0]!r}") from actor_error[0]
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    summary["train_wall_s"] = round(learner.wall_before + summary["wall_s"], 1)
    if learner.wall_before:
        summary["resumed_wall_s"] = round(learner.wall_before, 1)
    summary["run_dir"] = str(folder)
    summary["checkpoint"] = str(folder / "checkpoints" / "latest.pt")
    best = folder / "checkpoints" / "best.pt"
    summary["best_checkpoint"] = str(best) if best.exists() else None
    summary["eval_csv"] = str(folder / "eval.csv")
    summary["plot"] = str(folder / "eval.png")
    summary["minutes"] = cfg.minutes
    print(_progress_line(t0, learner, actor, replay), file=out, flush=True)
    if cfg.final_eval_episodes > 0 and summary["completed"] and not stop.is_set():
        final = held_out_evaluation(
            folder, cfg.task, cfg.final_eval_episodes, cfg.final_eval_seed, cfg.eval_workers,
            stop, out, record={
                "task": cfg.task, "fusion": cfg.fusion, "preset": cfg.preset, "seed": cfg.seed,
                "env_steps": summary["env_steps"], "updates": summary["updates"],
                "minutes": cfg.minutes, "train_wall_s": summary["train_wall_s"],
                "worst_model_loss_after_pretrain": summary["worst_model_loss_after_pretrain"],
            })
        if final is not None:
            summary.update({k: final[k] for k in FINAL_KEYS})
            summary["final_eval"] = str(folder / "final_eval.json")
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    write_json(folder / "summary.json", summary)
    return summary


FINAL_KEYS = ("final_eval_success", "random_success", "final_eval_return", "random_return",
              "final_eval_episodes", "final_eval_seed", "best_checkpoint")


def _either(a: threading.Event, b: threading.Event) -> threading.Event:
    """An event set as soon as `a` or `b` is (checked by a small watcher thread)."""
    both = threading.Event()

    def watch() -> None:
        while not both.is_set():
            if a.wait(0.1) or b.is_set():
                both.set()

    threading.Thread(target=watch, name="local-stop", daemon=True).start()
    return both
