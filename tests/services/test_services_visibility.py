"""What the service processes say (real processes on loopback): a progress line per role,
actors joining and leaving in the replay's and the learner's logs, and a warning from an
actor without acks and from a learner without a replay, which ends once the replay is up."""

from __future__ import annotations

from services.launch.cluster import Cluster

CLUSTER_RUN = "vis"  # the `cluster` fixture's run (tests/services/conftest.py)


def _says(cluster: Cluster, name: str, text: str):
    return lambda: text in cluster.log_tail(name, 200_000)


def test_services_report_progress_peers_and_silence(cluster):
    # an actor and a learner with no replay: each says so
    cluster.start_actor("a0", "--max-episode-steps", "20", "--chunk-steps", "4",
                        "--outbox", "4", "--ack-silence", "2", "--progress-every", "1")
    cluster.start_learner("--min-steps", "40", "--pretrain", "1", "--eval-every", "0",
                          "--steps", "100000000", "--replay-silence", "2",
                          "--progress-every", "1")
    cluster.wait_for(_says(cluster, "a0", "no acks from the replay for"), 120,
                     "the actor's no-ack warning")
    cluster.wait_for(_says(cluster, "learner", "no answer from replay 'replay' for"), 120,
                     "the learner's no-replay warning")
    actor_log = cluster.log_tail("a0", 200_000)
    assert "chunks unacknowledged" in actor_log and "is a replay serving run 'vis'" in actor_log

    # the replay comes up: both hear from it again, it sees the actor join and the learner
    # sees it too; every role prints its progress line
    cluster.start_replay("--capacity-steps", "5000", "--progress-every", "1")
    cluster.wait_for(_says(cluster, "a0", "acks from the replay again"), 120,
                     "the actor hearing acks again")
    cluster.wait_for(_says(cluster, "learner", "answer from replay 'replay' again"), 120,
                     "the learner hearing the replay again")
    cluster.wait_for(_says(cluster, "replay", "actor a0 joined"), 60, "the replay's join line")
    cluster.wait_for(_says(cluster, "learner", "actor a0 joined"), 60, "the learner's join line")
    cluster.wait_for(_says(cluster, "replay", "s] replay replay | steps"), 60,
                     "the replay's progress line")
    cluster.wait_for(_says(cluster, "learner", "s] learner | "), 60,
                     "the learner's progress line")
    cluster.wait_for(_says(cluster, "a0", "s] actor a0 | steps"), 60, "the actor's progress line")

    # the actor dies: both say it left
    cluster.kill("a0")
    cluster.wait_for(_says(cluster, "replay", "actor a0 left"), 60, "the replay's leave line")
    cluster.wait_for(_says(cluster, "learner", "actor a0 left"), 60, "the learner's leave line")
