"""Local launch: replay, learner and one actor with E envs in ONE process, through the same code.

    summary = run_local(LocalConfig(task="reach", env_steps=3000))

All three roles share one in-process Zenoh session (`open_session()` with the default config:
no sockets), so chunks, acks, batches and weights take exactly the paths they take between
processes (encode, Zenoh, decode). Threads: the actor's env loop, the learner's schedule (the
calling thread, so that SIGINT reaches it between updates), the replay's ingest and sample
threads, the learner's prefetchers, and a progress line on stderr every few seconds. One
Prometheus endpoint serves the three registries. The run folder
`runs/<task>-<fusion>-<timestamp>/` holds config.json, checkpoints/, eval.csv, eval.png and
summary.json.

Memory stays bounded: the replay holds at most `replay_capacity` steps (FIFO eviction of whole
episodes), the actor's outbox at most `outbox_capacity` chunks, every prefetch queue a few
batches; the rate limiter (`updates_per_step`) keeps the actor from outrunning the learner.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass
class LocalConfig:
    task: str = "reach"
    fusion: str = "vtt"  # vtt | concat | poe | mult
    preset: str = "cpu"
    env_steps: int = 4000  # budget: env steps over the run
    num_envs: int = 2  # E envs in the actor, inference batched over them
    min_env_steps: int = 500  # initial random collection before the first update
    pretrain_updates: int = 50  # model steps before the SLAC schedule
    updates_per_step: float = 0.05  # SLAC iterations per env step (the replay's rate limiter)
    eval_every_steps: int = 1000
    eval_episodes: int = 5
    publish_every: int = 5  # iterations between weight publications
    checkpoint_every: int = 100
    chunk_steps: int = 16
    outbox_capacity: int = 8  # chunks; small, so the actor stays close to the learner
    replay_capacity: int | None = None  # steps; default min(env_steps, 100_000)
    run_root: str = "runs"
    run_dir: str | None = None  # default: a new runs/<task>-<fusion>-<timestamp>
    resume: bool = False  # continue the checkpoint in run_dir (or the newest matching run)
    metrics_port: int | None = 9100  # None: no endpoint; 0: any free port
    threads: int = 2  # torch intra-op threads (one setting per process)
    device: str = "cpu"
    seed: int = 0
    progress_every_s: float = 5.0
    max_updates: int | None = None
    agent_overrides: dict = field(default_factory=dict)  # e.g. {"sac": {"batch_size": 16}}


def _progress_line(t0: float, learner, actor, replay, last: dict | None = None) -> str:
    """One status line; `last` ({"t", "steps"}) makes the rate cover the last interval."""
    now = time.monotonic()
    wall = now - t0
    last = last if last is not None else {"t": t0, "steps": 0}
    rate = (actor.steps - last["steps"]) / max(now - last["t"], 1e-9)
    last.update(t=now, steps=actor.steps)
    s = learner.summary()
    losses = s["losses"]
    parts = [
        f"[{wall:6.0f}s] {learner.phase:8s}",
        f"env_steps {learner.env_steps:>7d}",
        f"actor {actor.steps:>7d} ({rate:5.1f}/s)",
        f"updates {s['updates']:>6d}",
        f"v{s['weights_version']}",
        f"replay {replay.status_fields()['steps']}",
    ]
    if s["eval_success"] is not None:
        parts.append(f"eval success {s['eval_success']:.2f} return {s['eval_return']:.1f}")
    for key in ("model/total", "sac/critic", "sac/actor", "alignment/align"):
        if key in losses:
            parts.append(f"{key.split('/')[-1] if key != 'model/total' else 'model'} "
                         f"{losses[key]:.3g}")
    return " | ".join(parts)


def run_local(cfg: LocalConfig, stop: threading.Event | None = None,
              out=sys.stderr) -> dict:
    """Train with all roles in this process; returns the summary (also in summary.json)."""
    from services.actor import Actor, ActorConfig
    from services.builder import (
        agent_config,
        error_buffer,
        latest_run_dir,
        samples_per_insert,
        set_torch_threads,
        write_json,
    )
    from services.builder import run_dir as new_run_dir
    from services.learner import Learner, LearnerConfig
    from services.metrics import MetricsServer, ServiceMetrics
    from services.replay.server import ReplayConfig, ReplayServer
    from services.transport import open_session
    from vtt.config import to_dict

    stop = stop or threading.Event()
    t0 = time.monotonic()
    set_torch_threads(cfg.threads)
    if cfg.run_dir:
        folder = Path(cfg.run_dir)
    elif cfg.resume:
        folder = latest_run_dir(cfg.task, cfg.fusion, cfg.run_root)
        if folder is None:
            raise ValueError(f"--resume: no run {cfg.task}-{cfg.fusion}-* under {cfg.run_root}")
    else:
        folder = new_run_dir(cfg.task, cfg.fusion, cfg.run_root)
    folder.mkdir(parents=True, exist_ok=True)
    agent_cfg = agent_config(cfg.preset, cfg.fusion, cfg.task, device=cfg.device, seed=cfg.seed,
                             overrides=cfg.agent_overrides)
    run = "local"
    write_json(folder / "config.json", {"local": asdict(cfg), "agent": to_dict(agent_cfg)})

    registries = {name: ServiceMetrics(name) for name in ("replay", "learner", "actor")}
    http = None
    if cfg.metrics_port is not None:
        try:
            http = MetricsServer(cfg.metrics_port, [m.registry for m in registries.values()])
        except OSError:
            http = MetricsServer(0, [m.registry for m in registries.values()])
    session = open_session()  # in-process only: no sockets
    capacity = cfg.replay_capacity or min(max(cfg.env_steps, 1000), 100_000)
    spi = samples_per_insert(agent_cfg, cfg.updates_per_step)
    replay = ReplayServer(session, ReplayConfig(
        run=run, capacity_steps=capacity, action_dim=agent_cfg.action_dim,
        seq_len=agent_cfg.seq_len, min_size=max(cfg.min_env_steps, agent_cfg.seq_len + 1),
        samples_per_insert=spi,
        error_buffer=error_buffer(agent_cfg, spi, cfg.chunk_steps * cfg.num_envs) if spi else None,
        seed=cfg.seed), registries["replay"])
    learner = Learner(session, LearnerConfig(
        run=run, task=cfg.task, run_dir=str(folder), min_env_steps=cfg.min_env_steps,
        pretrain_updates=cfg.pretrain_updates, env_steps=cfg.env_steps,
        max_updates=cfg.max_updates, publish_every=cfg.publish_every,
        checkpoint_every=cfg.checkpoint_every, eval_every_steps=cfg.eval_every_steps,
        eval_episodes=cfg.eval_episodes, eval_seed=10_000 + cfg.seed, resume=cfg.resume),
        agent_cfg, registries["learner"])
    actor = Actor(session, ActorConfig(
        run=run, actor_id="local-0", task=cfg.task, num_envs=cfg.num_envs, seed=cfg.seed,
        chunk_steps=cfg.chunk_steps, outbox_capacity=cfg.outbox_capacity), agent_cfg,
        metrics=registries["actor"])
    print(f"vtt local: task={cfg.task} fusion={cfg.fusion} preset={cfg.preset} "
          f"env_steps={cfg.env_steps} run_dir={folder}"
          + (f" metrics={http.url}" if http else ""), file=out, flush=True)

    actor_done = threading.Event()
    actor_error: list[BaseException] = []

    def actor_main() -> None:
        try:
            actor.run(stop)
        except BaseException as exc:  # surfaced below; the learner is stopped too
            actor_error.append(exc)
            stop.set()
        finally:
            actor_done.set()

    def progress_main() -> None:
        last = {"t": time.monotonic(), "steps": 0}
        while not stop.wait(cfg.progress_every_s):
            print(_progress_line(t0, learner, actor, replay, last), file=out, flush=True)

    threads = [threading.Thread(target=actor_main, name="local-actor", daemon=True),
               threading.Thread(target=progress_main, name="local-progress", daemon=True)]
    summary: dict = {}
    try:
        replay.start()
        learner.start()
        actor.start()
        for t in threads:
            t.start()
        result = learner.run(stop)
        summary = {
            "task": cfg.task, "fusion": cfg.fusion, "preset": cfg.preset,
            "env_steps": result["env_steps"], "actor_steps": actor.steps,
            "updates": result["updates"], "iterations": result["iterations"],
            "weights_version": result["weights_version"],
            "final_eval_success": result["eval_success"],
            "final_eval_return": result["eval_return"],
            "completed": result["phase"] == "done",
        }
    finally:
        stop.set()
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
    summary["run_dir"] = str(folder)
    summary["checkpoint"] = str(folder / "checkpoints" / "latest.pt")
    summary["eval_csv"] = str(folder / "eval.csv")
    summary["plot"] = str(folder / "eval.png")
    write_json(folder / "summary.json", summary)
    print(_progress_line(t0, learner, actor, replay), file=out, flush=True)
    return summary
