"""`vtt up`: a router, a replay, a learner and K actors as processes on this host, watched.

The supervisor starts each role as its own `vtt` process, in order and each once the one
before it says it is ready (router, replay, learner, then the actors), with a free router
port and one run folder for all of them:

    runs/up-<task>-<fusion>-<stamp>/
        router.log replay.log learner.log actor-a0.log ...   every line each process printed
        replay/                                           the replay's segment log
        learner/                                          the learner's run folder
        command.toml                                      `vtt up --config` runs it again
        up.json                                           the launch: config, ports, argv,
                                                          the supervisor's pid, summaries

While they run it prints one line every `progress_every_s` seconds built from the roles'
own progress lines (`services.progress.parse_line`). An actor that exits is started again
after a backoff (1 s, doubling to 30 s; back to 1 s once it has run a minute), with a new
seed stream so that it does not replay its scenes. A router that exits is started again at
once on the same endpoint (every client session reconnects by itself: docs/OPERATIONS.md,
"Faults of the whole system"); the replay or the learner exiting ends the run (their
restarts are the orchestrator's job: compose, Kubernetes); a supervisor that dies takes the
roles with it (`services.launch.lifeline`: each gets SIGTERM).
The run stops after `minutes`, or on SIGINT/SIGTERM: the actors and the learner first (the
learner checkpoints), then the replay, then the router; a process that does not exit in
`stop_timeout_s` is killed. The summary (per-actor env steps and restarts, the learner's
own summary) is returned and written to up.json.

`resume` continues a stopped (or crashed) run in its folder: the replay reloads its segment
log, the learner continues its checkpoint (`--resume-if-any`: one stopped before its first
checkpoint starts afresh), and the actors start with new seed streams and only the random
steps the run still owes. Only the launch's resources may change (`RESUME_FREE`: the number
of actors and envs, threads, timings, the router port); `minutes` is the budget of the whole
run, earlier segments included, as for `vtt local --resume`. The summary counts every
segment's env steps and restarts, from up.json's last summary. While the run goes, that
summary is rewritten with every progress line (at least every `SNAPSHOT_EVERY_S`), marked
`"running": true`, so a supervisor killed outright leaves its counts up to its last line: a
resume then owes no random steps the run already took, and counts the segment's steps.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from dataclasses import asdict, replace
from pathlib import Path

from services.builder import agent_config, parse_overrides, repeated
from services.commands import actor as actor_command
from services.commands import learner as learner_command
from services.commands import replay as replay_command
from services.errors import UserError, writable_dir
from services.launch.children import Child, describe_exit, stop_in_order
from services.launch.ports import free_port
from services.launch.up_resume import previous_launch
from services.run_spec import RunSpec, UpConfig
from vtt.learning.checkpoint import write_json

log = logging.getLogger("vtt.up")

BACKOFF_FIRST_S, BACKOFF_MAX_S, BACKOFF_RESET_S = 1.0, 30.0, 60.0
SNAPSHOT_EVERY_S = 10.0  # up.json's running summary, when progress lines are off or rarer


class Up:
    """The supervisor; `run(stop)` until the budget or `stop`, then the summary."""

    def __init__(self, cfg: UpConfig, out=sys.stderr):
        if cfg.actors < 1:
            raise UserError(f"--actors must be >= 1, got {cfg.actors}")
        self.cfg, self.out = cfg, out
        self.agent_cfg = agent_config(cfg.preset, cfg.fusion, cfg.task, seed=cfg.seed,
                                      overrides=parse_overrides(cfg.agent_sets))
        stamp = time.strftime("%Y%m%d-%H%M%S")
        if cfg.resume and not cfg.run_dir:
            raise UserError("--resume needs --run-dir (the folder holding up.json)")
        self.folder = writable_dir(cfg.run_dir or Path(cfg.run_root)
                                   / f"up-{cfg.task}-{cfg.fusion}-{stamp}", "--run-dir")
        # earlier segments of a resumed run: their summaries, the last one cumulative
        self.segments: list[dict] = []
        if cfg.resume:
            launch = previous_launch(self.folder, cfg)
            self.segments = list(launch.get("segments", []))
            if "summary" in launch:
                self.segments.append(launch["summary"])
        elif (self.folder / "up.json").exists():
            raise UserError(f"{self.folder} already holds a run: pass --resume to continue "
                            "it, or choose another --run-dir")
        last = self.segments[-1] if self.segments else {}
        self.earlier_wall_s = float(last.get("run_wall_s", last.get("wall_s", 0.0)))
        self.earlier_env_steps = int(last.get("env_steps", 0))
        if cfg.minutes is not None and self.earlier_wall_s >= cfg.minutes * 60:
            raise UserError(f"--resume: the run in {self.folder} has already run "
                            f"{self.earlier_wall_s / 60:.1f} min of its --minutes "
                            f"{cfg.minutes:g}: give a larger budget")
        self.router_port = free_port(cfg.router_port or 7447)
        if cfg.router_port and self.router_port != cfg.router_port:
            raise UserError(f"--router-port {cfg.router_port}: in use")
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        stream = int(time.time()) if cfg.resume else 0  # a resumed run sees new scenes
        self.weights_key = self._weights_key()
        self.spec = RunSpec.distributed(cfg, self.agent_cfg, self.folder, self.random_steps_each(),
                                        stream, weights_key=self.weights_key)
        self.children = self._children()
        earlier_actors = last.get("actors", {})
        for ch in self.actors:
            ch.banked_steps = int(earlier_actors.get(ch.name, {}).get("env_steps", 0))
        self.restarts: dict[str, int] = {
            c.name: int(earlier_actors.get(c.name, {}).get("restarts", 0)) for c in self.actors}
        self._next_start: dict[str, float] = {}
        self._backoff: dict[str, float] = {c.name: BACKOFF_FIRST_S for c in self.actors}
        self.router_restarts = int(last.get("router_restarts", 0))
        self.t0 = time.monotonic()

    def _weights_key(self) -> str:
        """The weights key file: the given one (checked), or the run folder's own."""
        from proto.signing import WeightsKeyError, load_key, new_key_file

        path = Path(self.cfg.weights_key or self.folder / "weights.key")
        try:
            if self.cfg.weights_key is None and not path.exists():
                new_key_file(path)
            load_key(path)
        except WeightsKeyError as exc:
            raise UserError(str(exc)) from exc
        return str(path)

    # -- the processes ----------------------------------------------------------------------

    def _vtt(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "services.cli", *args]

    def _agent_flags(self) -> list[str]:
        """What the learner and every actor build the same AgentConfig from."""
        c = self.cfg
        return ["--fusion", c.fusion, "--preset", c.preset,
                *repeated("--set", c.agent_sets)]

    def _children(self) -> list[Child]:
        c, f = self.cfg, self.folder
        connect = [self.endpoint]
        children = [
            Child("router", "router", self._vtt("router", "--listen", self.endpoint,
                                                "--log", "error"), f / "router.log"),
            Child("replay", "replay", self._vtt(*replay_command.argv(
                self.spec.replay, connect, c.progress_every_s)), f / "replay.log"),
            Child("learner", "learner", self._vtt(*learner_command.argv(
                self.spec.learner, self._agent_flags(), c.seed, connect, c.threads,
                c.progress_every_s, summary_json=True)), f / "learner.log"),
        ]
        for i, actor in enumerate(self.spec.actors):
            children.append(Child(actor.actor_id, "actor", self._actor_argv(i, actor.seed_stream),
                                  f / f"actor-{actor.actor_id}.log"))
        return children

    def _actor_argv(self, index: int, seed_stream: int) -> list[str]:
        actor = replace(self.spec.actors[index], seed_stream=seed_stream)
        return self._vtt(*actor_command.argv(actor, self._agent_flags(), [self.endpoint],
                                             self.cfg.threads, self.cfg.progress_every_s,
                                             summary_json=True))

    def random_steps_each(self) -> int:
        """Each actor's share of the random steps the run still owes."""
        owed = max(0, self.cfg.min_env_steps - self.earlier_env_steps)
        return math.ceil(owed / self.cfg.actors)

    @property
    def actors(self) -> list[Child]:
        return [c for c in self.children if c.role == "actor"]

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    # -- running ----------------------------------------------------------------------------

    def say(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.0f}s] {text}", file=self.out, flush=True)

    def _start_in_order(self, stop: threading.Event) -> None:
        for ch in self.children:
            ch.start()
            self.say(f"{ch.name} started (pid {ch.pid}), log {ch.log_path}")
            if ch.role == "actor":
                continue
            deadline = time.monotonic() + self.cfg.ready_timeout_s
            while not ch.ready.wait(0.2):
                code = ch.poll()
                if code is not None:
                    ch.wait(5)
                    raise UserError(f"{ch.name} exited with {describe_exit(code)} before it "
                                    f"was ready: {ch.last_line} (log {ch.log_path})")
                if stop.is_set():
                    return
                if time.monotonic() > deadline:
                    raise UserError(f"{ch.name} not ready after {self.cfg.ready_timeout_s:.0f}"
                                    f" s (log {ch.log_path})")

    def _watch_actors(self) -> None:
        now = time.monotonic()
        for ch in self.actors:
            due = self._next_start.get(ch.name)
            if due is not None:
                if now >= due:
                    del self._next_start[ch.name]
                    index = int(ch.name[1:])
                    ch.start(self._actor_argv(index, int(time.time())))
                    self.say(f"{ch.name} restarted (pid {ch.pid}; restart "
                             f"{self.restarts[ch.name]})")
                continue
            code = ch.poll()
            if code is None:
                continue
            ch.wait(5)
            ran = now - ch.started_at
            backoff = BACKOFF_FIRST_S if ran >= BACKOFF_RESET_S else self._backoff[ch.name]
            self._backoff[ch.name] = min(backoff * 2, BACKOFF_MAX_S)
            self.restarts[ch.name] += 1
            self._next_start[ch.name] = now + backoff
            self.say(f"{ch.name} exited with {describe_exit(code)} after {ran:.0f} s "
                     f"({ch.last_line[:120]}); restart in {backoff:.0f} s")

    def _watch_router(self) -> None:
        """Start a router that exited again on the same endpoint, at once: the clients'
        sessions reconnect to it by themselves and nothing acked is lost."""
        ch = self.child("router")
        code = ch.poll()
        if code is None:
            return
        ch.wait(5)
        self.router_restarts += 1
        self.say(f"router exited with {describe_exit(code)} after "
                 f"{time.monotonic() - ch.started_at:.0f} s; restarting it on {self.endpoint} "
                 f"(restart {self.router_restarts})")
        ch.start()

    def _core_exit(self) -> Child | None:
        return next((c for c in self.children if c.role in ("replay", "learner")
                     and c.poll() is not None), None)

    def line(self) -> str:
        """The aggregated progress line."""
        parts = []
        lp = self.child("learner").progress
        if lp:
            f = lp["fields"]
            learner = [lp.get("phase", "?"), f"updates {f.get('updates', '?')}",
                       f.get("version", "v?")]
            if "eval success" in f:
                learner.append(f"eval {f['eval success']}")
            parts.append("learner " + " ".join(learner))
        else:
            parts.append("learner starting")
        rp = self.child("replay").progress
        parts.append(f"replay {rp['fields'].get('steps', '?')} steps" if rp else "replay -")
        alive = [a for a in self.actors if a.poll() is None]
        each, total = [], 0
        for a in self.actors:
            steps = a.env_steps()
            total += steps
            version = (a.progress or {}).get("fields", {}).get("version", "")
            each.append(f"{a.name} {steps}{' ' + version if version else ''}"
                        + ("" if a.poll() is None else " (down)"))
        parts.append(f"actors {len(alive)}/{len(self.actors)} steps {total} ("
                     + ", ".join(each) + ")")
        restarts = sum(self.restarts.values())
        if restarts:
            parts.append(f"restarts {restarts}")
        return " | ".join(["up", *parts])

    def run(self, stop: threading.Event) -> dict:
        cfg = self.cfg
        self._write_launch()
        deadline = (None if cfg.minutes is None
                    else self.t0 + cfg.minutes * 60 - self.earlier_wall_s)
        failure = None
        try:
            if self.segments:
                self.say(f"resuming {self.folder}: segment {len(self.segments) + 1}, "
                         f"{self.earlier_wall_s:.0f} s and {self.earlier_env_steps} env steps "
                         f"before; {self.random_steps_each()} random steps per actor")
            self._start_in_order(stop)
            self.say(f"up: router {self.endpoint}, {cfg.actors} actors, run folder "
                     f"{self.folder}" + (f", {cfg.minutes:g} min" if cfg.minutes else ""))
            next_line = time.monotonic() + cfg.progress_every_s
            every = min(cfg.progress_every_s or SNAPSHOT_EVERY_S, SNAPSHOT_EVERY_S)
            next_snapshot = time.monotonic() + every
            while not stop.wait(0.5):
                if deadline is not None and time.monotonic() >= deadline:
                    self.say("time is up: stopping")
                    break
                core = self._core_exit()
                if core is not None:
                    code = core.wait(5)
                    failure = (f"{core.name} exited with {describe_exit(code)}: "
                               f"{core.last_line} (log {core.log_path})")
                    break
                self._watch_router()
                self._watch_actors()
                if cfg.progress_every_s > 0 and time.monotonic() >= next_line:
                    next_line += cfg.progress_every_s
                    self.say(self.line())
                if time.monotonic() >= next_snapshot:  # what a kill -9 would leave
                    next_snapshot += every
                    self._write_launch(self.summary({}, None) | {"running": True})
        finally:
            codes = self.stop()
        summary = self.summary(codes, failure)
        self._write_launch(summary)
        return summary

    def _write_launch(self, summary: dict | None = None) -> None:
        """up.json: the config, the endpoint, each process's command line (and the summary)."""
        launch = {"config": asdict(self.cfg), "endpoint": self.endpoint, "pid": os.getpid(),
                  "argv": {c.name: c.argv for c in self.children}, "segments": self.segments}
        write_json(self.folder / "up.json", launch if summary is None
                   else {**launch, "summary": summary})

    def stop(self) -> dict[str, int | None]:
        """SIGTERM the actors and the learner, then the replay, then the router."""
        groups = [[(c.name, c.proc) for c in self.children
                   if c.role in group and c.proc is not None]
                  for group in (("actor", "learner"), ("replay",), ("router",))]
        codes: dict[str, int | None] = stop_in_order(
            groups, self.cfg.stop_timeout_s, say=lambda text: log.warning("%s", text))
        for c in self.children:
            c.drain()
        self.say("stopped: " + ", ".join(f"{n} {describe_exit(c) if c is not None else '-'}"
                                          for n, c in codes.items()))
        return codes

    def summary(self, codes: dict[str, int | None], failure: str | None) -> dict:
        learner = self.child("learner").summaries
        earlier = (self.segments[-1] if self.segments else {}).get("actors", {})
        actors = {a.name: {"env_steps": a.env_steps(), "restarts": self.restarts[a.name],
                           "episodes": int(earlier.get(a.name, {}).get("episodes", 0))
                           + sum(int(s.get("episodes", 0)) for s in a.summaries)}
                  for a in self.actors}
        # actors of earlier segments that this one does not run (a smaller --actors)
        actors |= {name: a for name, a in earlier.items() if name not in actors}
        wall_s = round(time.monotonic() - self.t0, 1)
        return {
            "run_dir": str(self.folder), "endpoint": self.endpoint,
            "segment": len(self.segments) + 1, "wall_s": wall_s,
            "run_wall_s": round(self.earlier_wall_s + wall_s, 1),
            "env_steps": sum(a["env_steps"] for a in actors.values()), "actors": actors,
            "learner": learner[-1] if learner else None, "exit": codes, "failure": failure,
            "router_restarts": self.router_restarts,
        }
