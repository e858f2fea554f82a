"""Local launch: replay, learner and one actor with E envs in ONE process, through the same code.

    summary = run_local(LocalConfig.named("reach-30min"))   # = vtt local --minutes 30

The roles' configs come from the run spec (`services/run_spec.py`: `LocalConfig`,
`RunSpec.local`); `services/local/roles.py` builds the roles (`build`) and `Roles.train` runs
them: the actor's env loop in a thread, the
learner's schedule in the calling thread, a progress line on stderr every few seconds. All
three share one in-process Zenoh session (`open_session()` with the default config: no
sockets), so chunks, acks, batches and weights take exactly the paths they take between
processes (encode, Zenoh, decode). One Prometheus endpoint serves the three registries. The
run folder `runs/<task>-<fusion>-<timestamp>/` holds config.json, checkpoints/ (latest.pt,
best.pt), eval.csv, eval.png, baseline.json and summary.json.

Wall-clock budget: with `minutes`, training ends once that many minutes have passed since
`run_local` began (initial collection and pre-training included; the learner's `deadline`),
or at the env-step budget, whichever comes first; the learner's last evaluation still runs.
Final evaluation: with `final_eval_episodes` > 0 (the command's default with `--minutes`:
100), a completed run then evaluates its best checkpoint (best.pt; latest.pt if none) over
that many deterministic episodes from reset seed `final_eval_seed` on (held out: they must
not overlap the periodic evaluation's seeds), beside the random policy on the same episodes,
and writes `final_eval.json` (each episode's record too: `vtt viz outcomes` draws them);
its figures become the summary's `final_eval_*` keys (without it those are the last periodic
evaluation's). What the summary holds, and the final evaluation, are
`services/local/summary.py`'s.

Resume: the replay persists its chunks in `<run_dir>/replay/` (a segment log, acked only once
fsynced), so a run stopped by SIGTERM or killed outright continues with `--resume`: the
learner from its latest checkpoint (every `checkpoint_every` iterations and at shutdown),
the replay from every chunk it acked, its rate limiter counting the reloaded steps as
already trained on (no burst of updates on old data). The budget spans the segments: with
`minutes`, the run's wall time at its last checkpoint counts against it. Which folder a run
takes, and whether it may resume there, is `services/local/folder.py`'s.

Memory stays bounded: the replay holds at most `replay_capacity` steps (FIFO eviction of whole
episodes), the actor's outbox at most `outbox_capacity` chunks, every prefetch queue a few
batches; the rate limiter (`updates_per_step`) keeps the actor from outrunning the learner.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from services.builder import agent_config, set_torch_threads
from services.errors import writable_dir
from services.local.folder import choose_folder
from services.local.roles import build
from services.local.summary import final_evaluation, output_paths, training_summary
from services.metrics import ServiceMetrics, serve_metrics
from services.progress import Rate, local_line
from services.run_spec import LocalConfig, RunSpec
from services.transport import open_session
from vtt.config import to_dict
from vtt.learning.checkpoint import write_json


def run_local(cfg: LocalConfig, stop: threading.Event | None = None,
              out=sys.stderr, on_folder: Callable[[Path], object] | None = None) -> dict:
    """Train with all roles in this process; returns the summary (also in summary.json).
    `on_folder(folder)` runs once the run folder is chosen and writable (`vtt local` saves
    its command.toml there)."""
    stop = stop or threading.Event()
    t0 = time.monotonic()
    set_torch_threads(cfg.threads)
    agent_cfg = agent_config(cfg.preset, cfg.fusion, cfg.task, device=cfg.device, seed=cfg.seed,
                             overrides=cfg.agent_overrides)
    folder = choose_folder(cfg, agent_cfg)
    writable_dir(folder, "--run-dir" if cfg.run_dir else "run folder")
    if on_folder is not None:
        on_folder(folder)
    write_json(folder / "config.json", {"local": asdict(cfg), "agent": to_dict(agent_cfg)})
    registries = {name: ServiceMetrics(name) for name in ("replay", "learner", "actor")}
    http = serve_metrics(cfg.metrics_port, [m.registry for m in registries.values()], "local")
    session = open_session()  # in-process only: no sockets
    try:
        roles = build(session, RunSpec.local(cfg, agent_cfg, folder), registries, t0)
        print(f"vtt local: task={cfg.task} fusion={cfg.fusion} preset={cfg.preset} "
              f"bf16={'on' if agent_cfg.bf16 else 'off'} env_steps={cfg.env_steps}"
              + (f" minutes={cfg.minutes:g}" if cfg.minutes is not None else "")
              + f" run_dir={folder}" + (f" metrics={http.url}" if http else ""),
              file=out, flush=True)
        learner, rate, reloaded = roles.learner, Rate(), []

        def resumed() -> None:  # the replay has reloaded its segment log
            reloaded.append(roles.replay.store.num_steps)
            if cfg.resume:
                print(f"vtt local: resumed at learner step {learner.counters['learner_step']}, "
                      f"env step {learner.env_steps}, {learner.wall_before:.0f}s of the run "
                      f"trained; replay reloaded {reloaded[0]} steps; envs reseeded from "
                      f"stream {roles.actor.cfg.seed_stream}", file=out, flush=True)

        result = roles.train(stop, lambda: local_line(t0, learner, roles.actor, roles.replay,
                                                      rate),
                             cfg.progress_every_s, out, replay_started=resumed)
    finally:
        if http is not None:
            http.close()
        session.close()
    summary = training_summary(cfg, result, roles.actor.core.summary())
    if cfg.resume:
        summary["replay_reloaded_steps"] = reloaded[0]
    if roles.replay.demos is not None:
        summary["demos"] = roles.replay.demos.summary
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    summary["train_wall_s"] = round(learner.wall_before + summary["wall_s"], 1)
    if learner.wall_before:
        summary["resumed_wall_s"] = round(learner.wall_before, 1)
    summary |= output_paths(folder) | {"minutes": cfg.minutes}
    print(local_line(t0, learner, roles.actor, roles.replay), file=out, flush=True)
    if cfg.final_eval_episodes > 0 and summary["completed"] and not stop.is_set():
        summary |= final_evaluation(cfg, folder, summary, stop, out)
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    write_json(folder / "summary.json", summary)
    return summary
