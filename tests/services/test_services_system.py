"""The services as separate OS processes on 127.0.0.1 (a Python Zenoh router between them):
training end to end, weight broadcast, metrics, and faults (kill -9 an actor, kill -9 and
restart the replay, stop and resume the learner, a rogue publisher)."""

from __future__ import annotations

import json
import signal
import time

import pytest

from proto import keys
from services.launch.cluster import Cluster
from services.replay.client import ReplayClient
from services.transport import ZenohConfig, open_session

AGENT = ["--preset", "tiny"]
LEARNER = ["--min-steps", "100", "--pretrain", "2", "--steps", "100000000", "--publish-every",
           "2", "--eval-every", "0", "--checkpoint-every", "20", "--prefetch", "1"]
ACTOR = ["--max-episode-steps", "40", "--chunk-steps", "8", "--resend-after", "1"]


def _client(cluster: Cluster):
    return open_session(ZenohConfig(mode="client", connect=[cluster.endpoint]))


def _updates(cluster: Cluster) -> float:
    return cluster.total(cluster.scrape("learner"), "vtt_learner_step")


def _received(cluster: Cluster, actor: str) -> float:
    return cluster.total(cluster.scrape(actor), "vtt_actor_weights_received_total")


@pytest.mark.slow  # 1.5-3 min; in CI's slow step to keep the default suite under 15 min
def test_training_weights_metrics_rogue_actor_kill_and_learner_resume(cluster, tmp_path):
    run_dir = str(tmp_path / "learner")
    cluster.start_replay("--capacity-steps", "20000")
    cluster.start_learner(*LEARNER, run_dir=run_dir)
    for i, a in enumerate(("a0", "a1")):
        cluster.start_actor(a, *ACTOR, "--seed", str(i))

    # the learner updates and both actors get at least two new weight versions
    cluster.wait_for(lambda: all(_received(cluster, a) >= 3 for a in ("a0", "a1")), 240,
                     "three weight versions at both actors")
    assert _updates(cluster) > 0
    series = {
        "replay": ["vtt_replay_steps_inserted_total", "vtt_replay_size_steps"],
        "learner": ["vtt_learner_updates_total", "vtt_learner_loss", "vtt_learner_alpha",
                    "vtt_learner_update_seconds_count", "vtt_learner_batch_wait_seconds_count",
                    "vtt_learner_weights_version", "vtt_learner_env_steps"],
        "a0": ["vtt_actor_env_steps_total", "vtt_actor_episodes_total",
               "vtt_actor_inference_seconds_count", "vtt_actor_outbox_chunks",
               "vtt_actor_policy_version", "vtt_actor_policy_lag_version",
               "vtt_actor_env_steps_per_second", "vtt_actor_episode_return"],
    }
    for name, wanted in series.items():
        got = cluster.scrape(name)
        missing = [w for w in wanted if not any(k == w or k.startswith(w + "{") for k in got)]
        assert not missing, f"{name} /metrics lacks {missing}"
    a0 = cluster.scrape("a0")
    assert cluster.total(a0, "vtt_actor_policy_version") >= 2

    # a rogue publisher on the run's keys: refused and counted, training goes on
    rogue = _client(cluster)
    try:
        before = cluster.total(cluster.scrape("replay"), "vtt_replay_rejected_total")
        for payload in (b"\x00not msgpack", b"\x81\xa6schema\x63", b"x" * 1000):
            rogue.put(keys.chunks("sys", "rogue"), payload)
        rogue.put(keys.chunks("sys", "a0"), b"\x80")  # under a real actor's key
        cluster.wait_for(lambda: cluster.total(cluster.scrape("replay"),
                                               "vtt_replay_rejected_total") >= before + 4,
                         30, "the replay counting the rogue chunks")
    finally:
        rogue.close()
    u = _updates(cluster)
    cluster.wait_for(lambda: _updates(cluster) > u, 60, "updates after the rogue input")

    # kill -9 an actor: training goes on; a restarted actor (same id) rejoins
    cluster.kill("a1")
    u, s0 = _updates(cluster), cluster.total(cluster.scrape("a0"), "vtt_actor_env_steps_total")
    cluster.wait_for(lambda: _updates(cluster) > u and cluster.total(
        cluster.scrape("a0"), "vtt_actor_env_steps_total") > s0, 60, "training without a1")
    cluster.start_actor("a1", *ACTOR, "--seed", "1")
    cluster.wait_for(lambda: cluster.total(cluster.scrape("a1"), "vtt_actor_acks_total") > 0
                     and _received(cluster, "a1") >= 1, 120, "the restarted a1 acked and acting")

    # SIGTERM the learner: it checkpoints and exits 0; --resume continues counters/versions
    version = cluster.total(cluster.scrape("learner"), "vtt_learner_weights_version")
    assert cluster.kill("learner", signal.SIGTERM) == 0, cluster.log_tail("learner")
    import torch

    ckpt = torch.load(f"{run_dir}/checkpoints/latest.pt", weights_only=True)
    saved = ckpt["counters"]
    assert saved["weights_version"] >= version and saved["learner_step"] > 0
    cluster.start_learner(*LEARNER, run_dir=run_dir, resume=True)
    cluster.wait_for(lambda: cluster.total(cluster.scrape("learner"), "vtt_learner_weights_version")
                     > saved["weights_version"] and _updates(cluster) > saved["learner_step"],
                     120, "the resumed learner publishing newer versions")
    cluster.wait_for(lambda: cluster.total(cluster.scrape("a0"), "vtt_actor_policy_version")
                     > saved["weights_version"], 60, "a0 acting with a post-resume version")


def test_replay_kill9_restart_loses_and_duplicates_nothing(cluster, tmp_path):
    data = str(tmp_path / "replay-data")
    cluster.start_replay("--capacity-steps", "20000", data_dir=data, fsync=True)
    steps = 400
    for i, a in enumerate(("r0", "r1")):
        cluster.start_actor(a, *ACTOR, "--outbox", "4", "--max-steps", str(steps),
                            "--drain", "90", "--json", "--seed", str(i))
    cluster.wait_for(lambda: cluster.total(cluster.scrape("replay"),
                                           "vtt_replay_steps_inserted_total") >= 120,
                     120, "some steps in the replay")
    cluster.kill("replay")  # kill -9 mid-run: the actors stall on their full outboxes
    time.sleep(2.0)
    cluster.start_replay("--capacity-steps", "20000", data_dir=data, fsync=True)
    for a in ("r0", "r1"):
        assert cluster.procs[a].wait(timeout=180) == 0, cluster.log_tail(a)
    summaries = [json.loads((tmp_path / f"{a}.log").read_text().strip().splitlines()[-1])
                 for a in ("r0", "r1")]
    assert all(s["outbox"] == 0 and s["env_steps"] == steps for s in summaries), summaries
    assert sum(s["resends"] for s in summaries) > 0, "the replay restart must cause resends"
    session = _client(cluster)
    try:
        status = ReplayClient(session, "sys").status(timeout=10)
    finally:
        session.close()
    assert status["chunks_reloaded"] > 0
    assert status["steps"] == 2 * steps, status  # none lost, none twice


def test_robot_actor_against_the_fake_robot_feeds_a_replay(tmp_path, port):
    """`vtt actor --env robot` with `vtt fake-robot`: its chunks are stored by a replay."""
    import subprocess
    import sys

    from services.replay.config import ReplayConfig
    from services.replay.server import ReplayServer
    from tests.conftest import free_port

    fake_port = free_port()
    robot_cfg = tmp_path / "robot.json"
    robot_cfg.write_text(json.dumps({
        "reset_mode": "auto", "settle_s": 0.0, "wrench_bias_samples": 3,
        "max_episode_steps": 12, "namespace": "cell9", "topics": {"goal_pose": "/goal_pose"},
        "zenoh": {"mode": "client", "connect": [f"tcp/127.0.0.1:{fake_port}"]}}))
    fake_cfg = tmp_path / "fake.json"
    fake_cfg.write_text(json.dumps({"namespace": "cell9", "topics": {"goal_pose": "/goal_pose"},
                                    "reset_mode": "auto"}))
    fake = subprocess.Popen([sys.executable, "-m", "services.cli", "fake-robot", "--listen",
                             f"tcp/127.0.0.1:{fake_port}", "--config", str(fake_cfg)],
                            stdout=subprocess.PIPE, text=True)
    session = open_session(ZenohConfig.loopback_listener(port))
    replay = ReplayServer(session, ReplayConfig(run="robot", capacity_steps=1000,
                                                task="pushing")).start()
    try:
        deadline = time.monotonic() + 60
        while not fake.stdout.readline().startswith("fake-robot ready"):
            assert time.monotonic() < deadline and fake.poll() is None, "fake robot not ready"
        actor = subprocess.run(
            [sys.executable, "-m", "services.cli", "actor", "--run", "robot", "--connect",
             f"tcp/127.0.0.1:{port}", "--env", "robot", "--robot-config", str(robot_cfg),
             "--task", "pushing", "--actor-id", "robot-0", "--chunk-steps", "4",
             "--max-steps", "20", "--drain", "20", "--json", "--insecure", *AGENT],
            capture_output=True, text=True, timeout=180)
        assert actor.returncode == 0, actor.stderr[-3000:]
        summary = json.loads(actor.stdout.strip().splitlines()[-1])
        assert summary["env_steps"] == 20 and summary["outbox"] == 0, summary
        st = replay.status_fields()
        assert st["steps"] == 20 and st["episodes"] >= 2 and st["chunks_rejected"] == 0, st
    finally:
        replay.close()
        session.close()
        fake.terminate()
        try:
            fake.wait(60)
        except subprocess.TimeoutExpired:
            from services.launch.cluster import process_stacks

            stacks = process_stacks(fake.pid)
            fake.kill()
            raise AssertionError(f"fake robot alive 60 s after SIGTERM:\n{stacks}") from None
