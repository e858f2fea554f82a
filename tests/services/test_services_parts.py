"""The actor's and learner's parts: outbox, chunker, checkpoints, curves, configs, and an
actor against a real in-process replay over a real Zenoh session (no sockets)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from proto.messages import StepChunk
from services.actor import Actor, ActorConfig, EpisodeChunker, Outbox
from services.builder import agent_config, parse_overrides, samples_per_insert
from services.errors import UserError
from services.learner.checkpoint import load_checkpoint, save_checkpoint
from services.learner.curves import CurveLog
from services.replay.server import ReplayConfig, ReplayServer
from services.transport import open_session
from tests.conftest import user_error


def test_outbox_backpressure_ack_and_resend():
    box = Outbox(capacity=2, resend_after_s=0.05)
    stop = threading.Event()
    assert box.put(1, b"a", stop, episode=7) and box.put(2, b"b", stop, episode=7)
    done = []
    t = threading.Thread(target=lambda: done.append(box.put(3, b"c", stop, episode=8)))
    t.start()
    time.sleep(0.2)
    assert not done, "put must block while the outbox is full"
    assert box.ack(1)
    t.join(2)
    assert done == [True] and len(box) == 2
    assert not box.ack(1), "a repeated ack is harmless"
    time.sleep(0.06)
    assert [s for s, _ in box.due()] == [2, 3], "resend oldest first"
    assert box.resends == 2 and box.due() == []
    assert box.has_earlier(8, 4) and not box.has_earlier(7, 2)
    assert box.drop_episode(8) == 1 and box.pending() == [2]
    stop.set()
    box.put(4, b"d", stop)
    assert not box.put(5, b"e", stop), "a stopped put returns False instead of blocking"
    assert box.put(5, b"e", force=True) and len(box) == 3, "force holds it over capacity"
    with pytest.raises(ValueError):
        Outbox(capacity=0)


def test_outbox_expedites_an_episodes_earlier_chunks_after_an_unknown_episode_nack():
    box = Outbox(capacity=8, resend_after_s=1.0, max_backoff=8)
    for seq in (1, 2, 3):
        box.put(seq, b"x", episode=7)
    box.put(4, b"y", episode=9)
    t = time.monotonic()
    for k in range(1, 4):  # three resends: each chunk's next wait is 8 s
        assert len(box.due(now=t + 2 ** k)) == 4
    now = t + 8.5
    assert box.due(now=now) == []
    assert box.expedite(7, 3) == 2  # seq 3 was nacked: 1 and 2 go now, 3 and 4 wait
    assert [s for s, _ in box.due(now=now)] == [1, 2]
    assert box.due(now=now + 1.5) == []  # the backoff starts over: 2 s to the next, not 8
    assert [s for s, _ in box.due(now=now + 2.0)] == [1, 2]


def _obs(i):
    return {"rgb": np.full((3, 84, 84), i % 255, np.uint8), "wrench": np.full(6, i, np.float32)}


def test_chunker_cuts_k_steps_and_carries_reset_obs_once():
    c = EpisodeChunker(3)
    c.reset(5, _obs(0), contact=True)
    chunks = [c.add(np.zeros(3), 1.0, False, i == 6, _obs(i + 1), False) for i in range(7)]
    got = [ch for ch in chunks if ch is not None]
    assert [len(ch["reward"]) for ch in got] == [3, 3, 1]
    assert [ch["first_step"] for ch in got] == [0, 3, 6]
    assert "reset_rgb" in got[0] and "reset_rgb" not in got[1]
    assert got[0]["reset_contact"] == 1.0 and got[2]["truncated"].tolist() == [True]
    assert got[1]["wrench"][0, 0] == 4.0  # o_4 follows a_3
    with pytest.raises(RuntimeError):
        c.add(np.zeros(3), 0.0, False, False, _obs(0), False)  # the episode ended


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


def test_agent_config_and_overrides():
    cfg = agent_config("cpu", "concat", "door", overrides={"sac": {"batch_size": 16}})
    assert cfg.action_dim == 5 and cfg.fusion.name == "concat" and cfg.sac.batch_size == 16
    assert parse_overrides(["a.b=1", "a.c=x", "d=true"]) == {"a": {"b": 1, "c": "x"}, "d": True}
    assert samples_per_insert(cfg, 0.5) == 0.5 * (32 + 16 + 32)
    with pytest.raises(UserError, match="unknown task 'juggling'"):
        agent_config("cpu", "vtt", "juggling")
    with pytest.raises(UserError, match="must look like section.field=value"):
        parse_overrides(["novalue"])
    with pytest.raises(UserError, match="sac.batch_size takes int, got 'x'"):
        agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.batch_size=x"]))
    lr_as_int = agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.lr=1"]))
    assert lr_as_int.sac.lr == 1.0 and isinstance(lr_as_int.sac.lr, float)


def test_actor_chunks_are_stored_by_a_real_replay_and_backpressure_holds():
    """An actor with 2 envs, against a replay on one in-process Zenoh session: every chunk is
    acked, the replay holds exactly the steps taken; without a replay the outbox fills and
    stepping pauses instead of dropping."""
    session = open_session()
    agent_cfg = agent_config("tiny", "vtt", "reach")
    replay = ReplayServer(session, ReplayConfig(run="t1", capacity_steps=5000, task="reach")).start()
    overrides = {"max_episode_steps": 20}
    actor = Actor(session, ActorConfig(run="t1", actor_id="a1", task="reach", num_envs=2,
                                       chunk_steps=8, env_overrides=overrides), agent_cfg)
    try:
        out = actor.run(max_steps=60)
        assert actor.outbox.wait_empty(10), f"unacked chunks: {actor.outbox.pending()}"
        st = replay.status_fields()
        assert st["steps"] == out["env_steps"] == 60
        assert st["episodes"] == 4 and st["chunks_stored"] == actor.outbox.acked
        assert out["episodes"] == 2 and out["policy_version"] == 0
    finally:
        actor.close()
        replay.close()
    # no replay: a 2-chunk outbox fills and the loop waits (no silent drop)
    lonely = Actor(session, ActorConfig(run="t2", actor_id="a2", task="reach", num_envs=1,
                                        chunk_steps=4, outbox_capacity=2, resend_after_s=0.2,
                                        env_overrides=overrides), agent_cfg)
    stop = threading.Event()
    t = threading.Thread(target=lambda: lonely.run(stop, max_steps=1000))
    t.start()
    time.sleep(4.0)
    try:
        assert lonely.steps <= 12, "stepping must pause once the outbox is full"
        assert len(lonely.outbox) == 2 and lonely.outbox.resends >= 2
    finally:
        stop.set()
        t.join(10)
        lonely.close()
        session.close()


def test_step_chunks_on_the_wire_match_the_contract():
    session = open_session()
    got = []
    sub = session.declare_subscriber("vtt/t3/chunks/*", lambda s: got.append(s.payload.to_bytes()))
    agent_cfg = agent_config("tiny", "vtt", "reach")
    actor = Actor(session, ActorConfig(run="t3", actor_id="a3", task="reach", chunk_steps=5,
                                       env_overrides={"max_episode_steps": 8}), agent_cfg)
    try:
        actor.run(max_steps=8)
        time.sleep(0.3)
        chunks = [StepChunk.decode(b, run="t3") for b in got]
        assert [c.first_step for c in chunks] == [0, 5]
        assert chunks[0].rgb0 is not None and chunks[1].rgb0 is None
        assert chunks[1].truncated[-1] and chunks[1].chunk_seq == chunks[0].chunk_seq + 1
        assert all(c.policy_version == 0 and c.task == "reach" for c in chunks)
    finally:
        actor.close()
        sub.undeclare()
        session.close()


def test_learner_reports_a_replay_min_size_below_its_min_steps(tmp_path, caplog):
    """Replay min_size 40 with a rate limit, learner waiting for 400 steps: the limiter holds
    the actor's inserts (it waits for samples the learner will not draw yet). The learner
    must say so, naming both numbers, and raise its collect_blocked gauge."""
    import logging

    from services.learner import Learner, LearnerConfig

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
        # goes; once their queues are full it stays, and the collection never finishes
        deadline = time.monotonic() + 30
        while not replay.status_fields()["inserts_blocked"] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert replay.status_fields()["inserts_blocked"] is True
        time.sleep(1.0)
        assert learner.env_steps < 400 and learner.collect_blocked
        text = " ".join(r.getMessage() for r in caplog.records)
        assert "cannot finish" in text and "min_size 40" in text and "400 steps" in text
        assert learner.m.collect_blocked._value.get() == 1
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


def test_viz_curves_overlays_runs_and_refuses_a_run_without_evaluations(tmp_path, capsys):
    import json as _json

    from services.cli import main

    for name, success in (("a", (0.1, 0.5)), ("b", (0.2, 0.3))):
        log = CurveLog(tmp_path / name)
        for steps, rate in zip((1000, 2000), success, strict=True):
            log.append({"env_steps": steps, "learner_step": steps, "weights_version": 1,
                        "success_rate": rate, "mean_return": 10 * rate, "episodes": 5,
                        "wall_s": 1.0})
    (tmp_path / "a" / "baseline.json").write_text(_json.dumps(
        {"success_rate": 0.2, "mean_return": -1.0}))
    out = tmp_path / "fig" / "both.png"
    assert main(["viz", "curves", str(tmp_path / "a"), str(tmp_path / "b"), "--labels",
                 "seed 0", "seed 1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "seed 0: 2 evaluations, last at 2000 env steps: success 0.50, return 5.0" in text
    assert "seed 1: 2 evaluations" in text and "success 0.30" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty").mkdir()
    assert "empty: no evaluations" in user_error(
        capsys, ["viz", "curves", str(tmp_path / "a"), str(tmp_path / "empty"), "--out", str(out)])
    assert "1 labels for 2 runs" in user_error(
        capsys, ["viz", "curves", str(tmp_path / "a"), str(tmp_path / "b"), "--labels", "x",
                 "--out", str(out)])
