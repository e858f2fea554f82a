"""Weight versions never repeat across learner restarts, and a resumed learner's gauges
start from its checkpoint (real learners, real Zenoh sessions, a real replay)."""

from __future__ import annotations

import threading
import time

from replay_probe import RUN

from proto import WeightsAnnounce, keys
from services.builder import agent_config
from services.learner.config import LearnerConfig
from services.learner.learner import Learner
from services.replay.synthetic import ChunkMaker


def learner(session, run_dir, resume=False) -> Learner:
    cfg = LearnerConfig(run=RUN, run_dir=str(run_dir), resume=resume, eval_every_steps=0,
                        status_every_s=0.2, sample_timeout_s=0.5, transfer_slack_s=1.0)
    return Learner(session, cfg, agent_config("tiny", "vtt", "reach"))


class Announces:
    """What an actor hears on weights/announce."""

    def __init__(self, session):
        self.versions: list[int] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.weights_announce(RUN), self._on)

    def _on(self, sample):
        a = WeightsAnnounce.decode(sample.payload.to_bytes(), run=RUN)
        with self._lock:
            self.versions.append(a.version)

    def wait(self, n: int, timeout: float = 10.0) -> list[int]:
        deadline = time.monotonic() + timeout
        while len(self.versions) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        return list(self.versions)

    def close(self):
        self._sub.undeclare()


def test_versions_never_repeat_after_a_crash_and_resume(sessions, tmp_path):
    """Learner A announces v1, v2, checkpoints (at v2, step 123), announces v3 and dies
    without a final checkpoint (kill -9). B resumes from that checkpoint: its first version
    must be above v3, not a second v3 naming other weights; its step gauge reads 123."""
    server_s, client_s = sessions
    heard = Announces(client_s)
    a = learner(server_s, tmp_path).start()
    try:
        a.publish()
        a.publish()
        a.counters["learner_step"] = 123
        a.checkpoint()
        a.publish()
        assert heard.wait(3) == [1, 2, 3]
    finally:
        a.close(checkpoint=False)  # the crash: nothing written after v3
    b = learner(server_s, tmp_path, resume=True)
    reg = b.metrics.registry
    assert reg.get_sample_value("vtt_learner_step") == 123  # before any update
    assert reg.get_sample_value("vtt_learner_weights_version") == 2
    try:
        b.start()  # a resumed learner serves its weights right away
        versions = heard.wait(4)
        assert versions[3:] == [4], versions
        assert b.publish() == 5
    finally:
        b.close(checkpoint=False)
        heard.close()


def test_a_learner_without_its_run_folder_starts_above_the_replays_versions(
    sessions, tmp_path, make_replay, probe
):
    """The run folder is lost: the replay still holds chunks acted on v7, so the new
    learner's versions start above 7."""
    make_replay()
    c = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=4).episode_chunks()[0]
    c.policy_version = 7
    probe.send_until_acked(c)
    fresh = learner(sessions[1], tmp_path / "new").start()
    try:
        deadline = time.monotonic() + 10
        while fresh.publisher.version < 7 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert fresh.publish() == 8
    finally:
        fresh.close(checkpoint=False)


def test_version_record_is_written_before_the_announce_and_read_strictly(sessions, tmp_path):
    import json

    import numpy as np
    import pytest

    from services.learner.weights_pub import WeightsPublisher

    path = tmp_path / "weights_version.json"
    heard = Announces(sessions[1])
    seen_on_disk = []
    sub = sessions[1].declare_subscriber(  # what the record says when an announce arrives
        keys.weights_announce(RUN),
        lambda s: seen_on_disk.append(json.loads(path.read_text())["highest_version"]))
    pub = WeightsPublisher(sessions[0], RUN, state_path=path).start()
    time.sleep(0.3)
    try:
        pub.publish(1, 0, {"w": np.zeros(2, np.float32)})
        pub.publish(2, 0, {"w": np.ones(2, np.float32)})
        assert heard.wait(2) == [1, 2]
        deadline = time.monotonic() + 5
        while len(seen_on_disk) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [v >= n for v, n in zip(seen_on_disk, (1, 2), strict=True)] == [True, True]
        with pytest.raises(ValueError):
            pub.publish(2, 0, {"w": np.ones(2, np.float32)})
    finally:
        pub.close()
        sub.undeclare()
        heard.close()
    assert WeightsPublisher(sessions[0], RUN, state_path=path).version == 2
    assert WeightsPublisher(sessions[0], "other", state_path=path).version == 0
    path.write_text("{not json")
    with pytest.raises(RuntimeError, match="cannot read the weights version record"):
        WeightsPublisher(sessions[0], RUN, state_path=path)


def test_a_learner_stopped_while_collecting_reports_that_phase(sessions, tmp_path):
    """No replay data ever arrives; the stop comes during the initial collection: the
    summary (and status) say "collect", not a phase the learner never reached."""
    server_s, _ = sessions
    stop = threading.Event()
    lr = learner(server_s, tmp_path).start()
    try:
        threading.Timer(1.0, stop.set).start()
        summary = lr.run(stop)
    finally:
        lr.close()
    assert summary["phase"] == "collect" and summary["updates"] == 0
