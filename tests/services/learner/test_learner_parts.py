"""The learner's parts: atomic weights-only checkpoints, the curve log, and the check of
the replay's min size against its own min steps."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from services.actor.actor import Actor
from services.actor.config import ActorConfig
from services.builder import agent_config
from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from services.transport import open_session
from vtt.learning.checkpoint import load_checkpoint, save_checkpoint
from vtt.learning.curves import CurveLog


def test_checkpoint_is_atomic_and_loads_weights_only(tmp_path):
    state = {"agent": {"w": torch.ones(3)}, "counters": {"learner_step": 4, "weights_version": 2},
             "config": {"seq_len": 8}}
    save_checkpoint(tmp_path, state)
    state["counters"]["learner_step"] = 9
    save_checkpoint(tmp_path, state, keep=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "step_000000009.pt"]
    back = load_checkpoint(tmp_path)
    assert back["counters"]["learner_step"] == 9 and torch.equal(back["agent"]["w"], torch.ones(3))
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nothing")


def test_curve_log_appends_csv_and_plots(tmp_path):
    log = CurveLog(tmp_path)
    for k in range(3):
        log.append({"env_steps": 100 * k, "learner_step": k, "weights_version": k,
                    "success_rate": k / 2, "mean_return": -k, "episodes": 2, "wall_s": k})
    assert [r["env_steps"] for r in log.rows()] == [0, 100, 200]
    png = log.plot("reach")
    assert png.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError):
        log.append({"env_steps": 1})


def test_learner_reports_a_replay_min_size_below_its_min_steps(tmp_path, caplog):
    """Replay min_size 40 with a rate limit, learner waiting for 400 steps: the limiter holds
    the actor's inserts (it waits for samples the learner will not draw yet). The learner
    must say so, naming both numbers, and raise its collect_blocked gauge."""
    import logging

    from services.learner.config import LearnerConfig
    from services.learner.learner import Learner

    session = open_session()
    agent_cfg = agent_config("tiny", "vtt", "reach", overrides={"alignment_loss": False})
    replay = ReplayServer(session, ReplayConfig(
        run="t3", capacity_steps=5000, action_dim=agent_cfg.action_dim,
        seq_len=agent_cfg.seq_len, min_size=40, samples_per_insert=2.0,
        error_buffer=40.0)).start()
    learner = Learner(session, LearnerConfig(
        run="t3", run_dir=str(tmp_path), min_env_steps=400, pretrain_updates=1, env_steps=1000,
        eval_every_steps=0, status_every_s=0.2), agent_cfg)
    actor = Actor(session, ActorConfig(run="t3", actor_id="a3", task="reach", num_envs=1,
                                       chunk_steps=4, env_overrides={"max_episode_steps": 20}),
                  agent_cfg)
    stop = threading.Event()
    threads = [threading.Thread(target=lambda: actor.run(stop, max_steps=1000)),
               threading.Thread(target=lambda: learner.run(stop))]
    caplog.set_level(logging.ERROR, logger="services.learner.learner")
    try:
        for t in threads:
            t.start()
        deadline = time.monotonic() + 60
        while not learner.collect_blocked and time.monotonic() < deadline:
            time.sleep(0.2)
        assert learner.collect_blocked, f"not reported; replay {replay.status_fields()}"
        assert learner.env_steps < 400 and learner.phase == "collect"
        # while the learner's prefetchers still draw their first batches the hold comes and
        # goes (for longer on a loaded machine); once their queues are full it stays, and the
        # collection never finishes
        def held() -> bool:
            return replay.status_fields()["inserts_blocked"] and learner.collect_blocked

        deadline = time.monotonic() + 60
        while not held() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert held(), f"replay {replay.status_fields()}"
        text = " ".join(r.getMessage() for r in caplog.records)
        assert "cannot finish" in text and "min_size 40" in text and "400 steps" in text
        assert learner.m.collect_blocked._value.get() == 1
        time.sleep(1.0)
        assert learner.env_steps < 400 and learner.phase == "collect"
    finally:
        stop.set()
        for t in threads:
            t.join(20)
        actor.close()
        learner.close(checkpoint=False)
        replay.close()
        session.close()
    # a collection that is only slow (inserts not held) is not reported
    learner._check_collect({"inserts_blocked": False})
    assert not learner.collect_blocked and learner.m.collect_blocked._value.get() == 0
