"""`services.local_spec`: local mode's role configs, each shared value derived once."""

from __future__ import annotations

from pathlib import Path

from services.builder import agent_config, eval_seed, replay_pacing
from services.local_spec import RUN, LocalConfig, RunSpec


def test_the_three_role_configs_agree_on_what_they_share(tmp_path):
    cfg = LocalConfig(task="pushing", seed=4, env_steps=3000, min_env_steps=700,
                      updates_per_step=0.5, num_envs=3, chunk_steps=8, eval_episodes=7,
                      env_overrides={"max_episode_steps": 60}, minutes=2.5)
    agent = agent_config("tiny", "vtt", "pushing")
    spec = RunSpec.local(cfg, agent, tmp_path)
    assert spec.agent is agent and spec.minutes == 2.5
    assert spec.replay.run == spec.learner.run == spec.actor.run == RUN
    assert spec.replay.task is None and spec.replay.action_dim == agent.action_dim
    assert spec.replay.seq_len == agent.seq_len
    paced = replay_pacing(agent, 0.5, 700, 8 * 3)  # an insert: a chunk from every env at once
    assert {k: getattr(spec.replay, k) for k in paced} == paced
    assert spec.replay.capacity_steps == 3000 and spec.replay.seed == 4
    assert Path(spec.replay.data_dir) == tmp_path / "replay"
    assert spec.learner.task == spec.actor.task == "pushing"
    assert spec.learner.run_dir == str(tmp_path) and spec.learner.min_env_steps == 700
    assert spec.learner.eval_seed == eval_seed(4) and spec.learner.eval_episodes == 7
    assert spec.learner.env_overrides == spec.actor.env_overrides == {"max_episode_steps": 60}
    assert spec.actor.num_envs == 3 and spec.actor.chunk_steps == 8 and spec.actor.seed == 4


def test_replay_capacity_and_persistence_follow_the_knobs(tmp_path):
    agent = agent_config("tiny", "vtt", "reach")
    small = RunSpec.local(LocalConfig(env_steps=200, persist_replay=False), agent, tmp_path)
    assert small.replay.capacity_steps == 1000 and small.replay.data_dir is None
    big = RunSpec.local(LocalConfig(env_steps=10**9), agent, tmp_path)
    assert big.replay.capacity_steps == 100_000
    given = RunSpec.local(LocalConfig(replay_capacity=5000), agent, tmp_path)
    assert given.replay.capacity_steps == 5000


def test_train_ends_and_raises_when_the_actor_fails(tmp_path):
    """An actor env's worker process dies: the actor's loop fails, the learner (waiting for
    its initial collection) stops, every role is closed and train raises naming the actor."""
    import os
    import signal
    import threading
    import time

    import pytest

    from services.local_spec import build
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
