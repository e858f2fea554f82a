"""A demonstration set in the replay: every model and SAC batch draws `demo_ratio` of its
windows from it, the alignment step's pairs none; the limiter counts online inserts only;
a set of another task is refused."""

from __future__ import annotations

import numpy as np
import pytest
from replay_probe import RUN

from proto.messages import DEMO_WINDOWS, ErrorReply
from services.data.demos import DemoError, record_demos
from services.replay.client import ReplayClient
from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from services.replay.synthetic import ChunkMaker


@pytest.fixture(scope="module")
def demo_set(tmp_path_factory):
    """Three random reach episodes of 12 steps (windows of 4 steps fit in them)."""
    out = tmp_path_factory.mktemp("demos") / "reach"
    record_demos("reach", episodes=3, out=out, policy="random", chunk_steps=5,
                 env_overrides={"max_episode_steps": 12}, progress=None)
    return out


def _marks(batch, demo_actions: set) -> list[bool]:
    """Per window: does it hold a demonstrated action? (A window's first action can be the
    zero before an episode's first step, which the online synthetic chunks also hold.)"""
    return [any(tuple(np.round(a, 6)) in demo_actions for a in row) for row in batch["action"]]


def test_batches_hold_the_demo_fraction(sessions, probe, demo_set):
    from services.data.demos import read_demos

    _, chunks = read_demos(demo_set)
    demo_actions = {tuple(np.round(a, 6)) for c in chunks for a in c.action}
    cfg = ReplayConfig(run=RUN, capacity_steps=2000, task="reach", seq_len=4, sample_threads=1,
                       min_size=10, demos=str(demo_set), demo_ratio=0.25)
    srv = ReplayServer(sessions[0], cfg).start()
    try:
        assert srv.demos.summary["episodes"] == 3 and srv.demos.summary["windows"] > 0
        assert srv.limiter.inserts == 0  # the demonstrations are no inserts
        got = srv.sample_arrays("model", 8, timeout=0.05)
        assert isinstance(got, ErrorReply)  # min_size counts online steps only
        maker = ChunkMaker(RUN, probe.actor_id, chunk_steps=5, episode_steps=10)
        for _ in range(2):
            for chunk in maker.episode_chunks():
                assert probe.send_until_acked(chunk).status == "stored"
        for kind in ("model", "sac"):
            batch = srv.sample_arrays(kind, 8, timeout=1.0)
            marks = _marks(batch, demo_actions)
            assert marks == [False] * 6 + [True] * 2, kind  # round(0.25 * 8) = 2, at the end
            assert batch[DEMO_WINDOWS] == 2, kind  # the batch says so
            assert batch["rgb"].shape[:2] == (8, 5)
            # over the wire too: the Batch's header carries the count to the learner
            wired = ReplayClient(sessions[1], RUN).sample(kind, 8, timeout=5.0)
            assert wired[DEMO_WINDOWS] == 2, kind
            assert _marks(wired, demo_actions) == marks
        pairs = srv.sample_arrays("misaligned", 8, timeout=1.0)
        assert not any(_marks(pairs, demo_actions))
        assert DEMO_WINDOWS not in pairs
        assert srv.status_fields()["demo_windows"] == srv.demos.summary["windows"]
    finally:
        srv.close()


def test_a_set_of_another_task_is_refused(sessions, demo_set):
    cfg = ReplayConfig(run=RUN, capacity_steps=2000, task="pushing", sample_threads=1,
                       demos=str(demo_set))
    with pytest.raises(DemoError, match="recorded for task 'reach', this run has 'pushing'"):
        ReplayServer(sessions[0], cfg)
    with pytest.raises(ValueError, match="demo_ratio must be in"):
        ReplayConfig(run=RUN, task="reach", demos=str(demo_set), demo_ratio=1.0)
