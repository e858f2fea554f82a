"""Local mode's three roles, built from a run spec on one session (`build`) and run side by
side in this process (`Roles.train`: the actor's env loop in a thread, the learner's schedule
in the caller's, a progress line, then the close order).

    spec = RunSpec.local(cfg, agent_cfg, folder)            # services/run_spec.py
    roles = build(session, spec, registries)    # roles.replay, roles.learner, roles.actor
    result = roles.train(stop, progress_line, every_s=5.0)   # the learner's result
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from services.actor.actor import Actor
from services.learner.learner import Learner
from services.metrics import ServiceMetrics
from services.replay.server import ReplayServer
from services.run_spec import RunSpec


@dataclass
class Roles:
    replay: ReplayServer
    learner: Learner
    actor: Actor

    def train(self, stop: threading.Event, progress: Callable[[], str] | None = None,
              every_s: float = 5.0, out=sys.stderr,
              replay_started: Callable[[], object] | None = None) -> dict:
        """Start the replay (then call `replay_started()`: a resumed replay has reloaded its
        chunks by then), the learner and the actor; run the actor's env loop in a thread and
        the learner's schedule in the calling thread (so that SIGINT reaches it between
        updates) until it ends, `stop` is set or the actor fails; every `every_s` seconds
        print `progress()` on `out`. Then close the actor, the learner (its final checkpoint)
        and the replay, in that order, whatever happened. Returns the learner's result;
        RuntimeError when the actor failed."""
        actor_done = threading.Event()
        actor_error: list[BaseException] = []
        halt = threading.Event()  # ends the actor and the progress line; `stop` is the caller's
        failed = threading.Event()  # the actor failed: the learner stops too

        def actor_main() -> None:
            try:
                self.actor.run(halt)
            except BaseException as exc:  # raised below, once the learner has stopped
                actor_error.append(exc)
                failed.set()
            finally:
                actor_done.set()

        def progress_main() -> None:
            while not halt.wait(every_s):
                print(progress(), file=out, flush=True)

        threads = [threading.Thread(target=actor_main, name="local-actor", daemon=True)]
        if progress is not None:
            threads.append(threading.Thread(target=progress_main, name="local-progress",
                                            daemon=True))
        learner_stop = either(stop, failed)
        try:
            self.replay.start()
            if replay_started is not None:
                replay_started()
            self.learner.start()
            self.actor.start()
            for t in threads:
                t.start()
            result = self.learner.run(learner_stop)
        finally:
            halt.set()
            learner_stop.set()  # ends its watcher
            if threads[0].ident is not None:  # the actor's loop was started
                actor_done.wait(timeout=30)
            self.actor.close()
            self.learner.close()  # the final checkpoint
            self.replay.close()
        if actor_error:
            raise RuntimeError(f"the actor failed: {actor_error[0]!r}") from actor_error[0]
        return result


def either(a: threading.Event, b: threading.Event) -> threading.Event:
    """An event set as soon as `a` or `b` is (checked by a small watcher thread)."""
    both = threading.Event()

    def watch() -> None:
        while not both.is_set():
            if a.wait(0.1) or b.is_set():
                both.set()

    threading.Thread(target=watch, name="local-stop", daemon=True).start()
    return both


def build(session, spec: RunSpec, registries: dict[str, ServiceMetrics],
          t0: float | None = None) -> Roles:
    """The three roles of `spec` on `session` (not started). A resumed learner has loaded its
    checkpoint here: its deadline counts the run's earlier segments (`t0`: when this one
    began), and the actor's envs take the learner's env steps as their seed stream."""
    replay = ReplayServer(session, spec.replay, registries["replay"])
    learner = Learner(session, spec.learner, spec.agent, registries["learner"])
    if spec.minutes is not None:
        start = time.monotonic() if t0 is None else t0
        learner.deadline = start + 60.0 * spec.minutes - learner.wall_before
    stream = learner.env_steps if spec.learner.resume else 0
    actor = Actor(session, replace(spec.actor, seed_stream=stream), spec.agent,
                  metrics=registries["actor"])
    return Roles(replay, learner, actor)
