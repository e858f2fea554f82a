"""`services.local.roles`: local mode's three roles built from a run spec and run side by side."""

from __future__ import annotations

from services.builder import agent_config
from services.local.roles import build
from services.run_spec import LocalConfig, RunSpec


def test_train_ends_and_raises_when_the_actor_fails(tmp_path):
    """An actor env's worker process dies: the actor's loop fails, the learner (waiting for
    its initial collection) stops, every role is closed and train raises naming the actor."""
    import os
    import signal
    import threading
    import time

    import pytest

    from services.metrics import ServiceMetrics
    from services.transport import open_session

    cfg = LocalConfig(env_steps=400, min_env_steps=200, num_envs=1, env_workers=True,
                      eval_every_steps=0, persist_replay=False, preset="tiny")
    agent = agent_config("tiny", "vtt", "reach")
    session = open_session()
    try:
        registries = {n: ServiceMetrics(n) for n in ("replay", "learner", "actor")}
        roles = build(session, RunSpec.local(cfg, agent, tmp_path), registries)
        worker = roles.actor.core.envs[0]
        os.kill(worker.pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match="the actor failed") as info:
            roles.train(threading.Event(), every_s=0.5)
        assert time.monotonic() - t0 < 60
        assert info.value.__cause__ is not None
        assert roles.learner.env_steps < cfg.min_env_steps  # it never trained
    finally:
        session.close()
