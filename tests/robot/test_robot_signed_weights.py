"""A robot actor takes only the learner's weights: a real `vtt actor --env robot` process
against the fake robot, fed over real Zenoh by a signing publisher and a forger."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import zenoh

from proto import keys
from proto.messages import Weights
from proto.signing import load_key, new_key_file
from services.builder import agent_config
from services.launch.cluster import Cluster, scrape_port
from services.learner.weights_pub import WeightsPublisher
from services.transport import ZenohConfig, open_session
from tests.conftest import free_port
from tests.robot.test_robot_fake import ROOT, FakeRobotProcess

RUN = "signed"


def actor_weights():
    from vtt.agent import SlacAgent
    from vtt.weights import to_numpy

    return to_numpy(SlacAgent(agent_config("tiny", "vtt", "pushing")).actor_weights())


def actor_cmd(config, port, *extra, metrics: int = -1):
    return [sys.executable, "-m", "services.cli", "actor", "--env", "robot", "--task", "pushing",
            "--preset", "tiny", "--robot-config", str(config), "--run", RUN,
            "--connect", f"tcp/127.0.0.1:{port}", "--metrics-port", str(metrics), "--drain",
            "0", "--progress-every", "0", *extra]


def test_the_robot_actor_refuses_forged_weights_and_acts_on_the_learners(tmp_path):
    fake = FakeRobotProcess(tmp_path)
    port = free_port()
    session = open_session(ZenohConfig.loopback_listener(port))
    key_path = new_key_file(tmp_path / "weights.key")
    arrays = actor_weights()
    learner = WeightsPublisher(session, RUN, key=load_key(key_path)).start()
    learner.publish(3, 300, arrays)
    # the forger: a second queryable on the weights key with higher versions, one unsigned
    # and one signed with a key of its own, and announcements of them
    forged = [Weights.from_arrays(RUN, 99, 9900, arrays).encode(),
              Weights.from_arrays(RUN, 98, 9800, arrays)
              .signed(load_key(new_key_file(tmp_path / "forger.key"))).encode()]

    def answer(query: zenoh.Query) -> None:
        for payload in forged:
            query.reply(keys.weights(RUN), payload)

    forger = session.declare_queryable(keys.weights(RUN), answer)
    stop = threading.Event()
    announcer = session.declare_publisher(keys.weights_announce(RUN))

    def announce():
        ann = Weights.from_arrays(RUN, 99, 9900, arrays).announce().encode()
        while not stop.wait(0.5):
            announcer.put(ann)

    threading.Thread(target=announce, daemon=True).start()
    config = fake.robot_config(tmp_path)
    try:
        refused = subprocess.run(actor_cmd(config, port, "--max-steps", "5"), cwd=ROOT,
                                 capture_output=True, text=True, timeout=120)
        assert refused.returncode == 2
        assert refused.stderr.strip().splitlines()[-1].startswith(
            "vtt actor: error: robot actor refused: anyone who reaches the router")
        mport = free_port()
        proc = subprocess.Popen(actor_cmd(config, port, "--weights-key", str(key_path),
                                          "--json", metrics=mport),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        deadline = time.monotonic() + 120  # acting on v3, forged replies counted, stepping
        while time.monotonic() < deadline and proc.poll() is None:
            m = scrape_port(mport)
            if m and (Cluster.total(m, "vtt_actor_policy_version") == 3
                      and Cluster.total(m, "vtt_actor_env_steps_total") >= 20):
                break
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err[-3000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["policy_version"] == 3 and summary["env_steps"] >= 20, summary
        assert summary["versions_received"] == 1
        assert summary["rejected"].get("bad_signature", 0) >= 2  # both forged replies
        assert summary["policy_lag"] == 0  # the forged announcements raised nothing
    finally:
        stop.set()
        forger.undeclare()
        learner.close()
        session.close()
        fake.close()
