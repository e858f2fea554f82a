"""Network partitions between real hosts (one Linux network namespace per host, joined by a
bridge): an actor host's link taken down for 30 s, then the learner host's; nothing is
dropped, nothing is stored twice, and every process resumes by itself. Plain TCP through
`vtt router` (the TLS path is tests/deploy/test_multihost_netns.py's)."""

from __future__ import annotations

import json
import time

import pytest

from tests.deploy.test_multihost_netns import AGENT, Hosts, _ip, make_network

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

HOSTS = ("router", "store", "learn", "act1", "act2")
METRICS = {"replay": 9101, "learner": 9102, "a1": 9110, "a2": 9111}
LEARNER = ["--min-steps", "100", "--pretrain", "2", "--steps", "100000000", "--publish-every",
           "2", "--eval-every", "0", "--checkpoint-every", "50", "--prefetch", "1",
           "--threads", "1", "--replay-silence", "5", "--progress-every", "2"]
STEPS = 1200
ACTOR = ["--max-episode-steps", "40", "--chunk-steps", "8", "--resend-after", "1",
         "--outbox", "8", "--max-steps", str(STEPS), "--drain", "120", "--json",
         "--ack-silence", "5"]
CUT_S = 30.0


@pytest.fixture
def network():
    yield from make_network(HOSTS)


def link(net, host: str, state: str) -> None:
    _ip("-n", net.ns[host], "link", "set", "eth0", state)


def test_partitioned_hosts_pause_and_resume_and_the_replay_counts_every_step_once(
        network, tmp_path):
    net = network
    endpoint = f"tcp/{net.addr['router']}:7447"
    hosts = Hosts(net, tmp_path, METRICS)
    try:
        hosts.start("router", "router", "router", "--listen", endpoint)
        hosts.wait_for(lambda: "vtt router: up" in hosts.tail("router"), 60, "the router")
        common = ["--run", "part", "--connect", endpoint, "--task", "reach"]
        hosts.start("replay", "store", "replay", *common, "--mode", "client",
                    "--capacity-steps", "20000", "--no-fsync",
                    "--metrics-port", str(METRICS["replay"]))
        hosts.start("learner", "learn", "learner", *common, *AGENT, *LEARNER, "--run-dir",
                    str(tmp_path / "learner"), "--metrics-port", str(METRICS["learner"]))
        # a2 first, a1 once the learner publishes: a1's budget is then nearly whole at the cut
        # (started together, an actor could take all its steps before the first weights)
        for i, (name, host) in reversed(list(enumerate((("a1", "act1"), ("a2", "act2"))))):
            hosts.start(name, host, "actor", *common, *AGENT, *ACTOR, "--actor-id", name,
                        "--seed", str(i), "--metrics-port", str(METRICS[name]))
            hosts.wait_for(lambda n=name: hosts.metric(n, "vtt_actor_weights_received_total")
                           >= 1, 420, f"weights at {name}'s host",
                           may_exit=("a2",) if name == "a1" else ())

        # actor host 1 cut off: it steps until its outbox is full, then pauses
        link(net, "act1", "down")
        t_cut = time.monotonic()
        hosts.wait_for(lambda: hosts.metric("a1", "vtt_actor_outbox_chunks") >= 8, CUT_S,
                       "a1's outbox to fill", may_exit=("a2",))
        paused = hosts.metric("a1", "vtt_actor_env_steps_total")
        time.sleep(max(0.0, CUT_S - (time.monotonic() - t_cut)))
        assert hosts.metric("a1", "vtt_actor_env_steps_total") == paused  # backpressure
        assert paused < STEPS
        link(net, "act1", "up")
        t_up = time.monotonic()
        hosts.wait_for(lambda: hosts.metric("a1", "vtt_actor_env_steps_total") > paused, 120,
                       "a1 stepping again", may_exit=("a2",))
        a1_recovery = time.monotonic() - t_up

        # the learner host cut off: it says so, then resumes
        before = hosts.metric("learner", "vtt_learner_step")
        link(net, "learn", "down")
        hosts.wait_for(lambda: hosts.metric("learner", "vtt_learner_replay_silence_seconds")
                       > 0, 60, "the learner to report the replay's silence",
                       may_exit=("a1", "a2"))
        assert "no answer from replay 'replay'" in hosts.tail("learner", 20000)
        time.sleep(5.0)
        link(net, "learn", "up")
        t_up = time.monotonic()
        hosts.wait_for(lambda: hosts.metric("learner", "vtt_learner_step") > before + 4
                       and hosts.metric("learner", "vtt_learner_replay_silence_seconds") == 0,
                       180, "the learner training again", may_exit=("a1", "a2"))
        learner_recovery = time.monotonic() - t_up
        assert "again after" in hosts.tail("learner", 20000)

        summaries = {}
        for a in ("a1", "a2"):
            _host, proc = hosts.procs[a]
            assert proc.wait(timeout=300) == 0, hosts.tail(a)
            summaries[a] = json.loads(hosts.tail(a, 4000).strip().splitlines()[-1])
        assert all(s["outbox"] == 0 and s["env_steps"] == STEPS for s in summaries.values())
        assert hosts.metric("replay", "vtt_replay_steps_inserted_total") == 2 * STEPS
        for name in ("router", "replay", "learner"):
            assert hosts.procs[name][1].poll() is None, f"{name} exited"
        print(f"partition: a1 cut {CUT_S:.0f} s (paused at {paused:.0f} steps, outbox full), "
              f"stepping again {a1_recovery:.1f} s after its link came back; learner cut, "
              f"training again {learner_recovery:.1f} s after; replay stored "
              f"{2 * STEPS} of {2 * STEPS} steps, a1 resends {summaries['a1']['resends']}")
    finally:
        hosts.stop()
