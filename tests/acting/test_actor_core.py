"""The actor core with no transport: real reach envs, chunks into a list, weights offered by
hand. The random phase, the versions chunks carry, the weight swap and its refusals, and no
step lost."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vtt import envs
from vtt.acting import ActorCore, ActorObserver, ChunkList
from vtt.agent import SlacAgent
from vtt.config import preset
from vtt.weights import to_numpy


class _Heard(ActorObserver):
    def __init__(self):
        self.steps, self.episodes, self.weights_loaded, self.rejects = 0, [], [], []

    def step(self):
        self.steps += 1

    def episode(self, episode_return, success, mean_return, mean_success):
        self.episodes.append((episode_return, success))

    def weights(self, version):
        self.weights_loaded.append(version)

    def rejected(self, reason):
        self.rejects.append(reason)


@pytest.fixture
def core_parts():
    cfg = preset("tiny")
    made = [envs.make("reach", seed=i, max_episode_steps=12) for i in range(2)]
    weights = to_numpy(SlacAgent(cfg).actor_weights())
    yield cfg, made, weights
    for env in made:
        env.close()


def _steps(chunks):
    return sum(len(c["reward"]) for c, _ in chunks)


def test_random_phase_then_the_offered_weights_act(core_parts):
    cfg, made, weights = core_parts
    adder, heard = ChunkList(), _Heard()
    core = ActorCore(made, cfg, adder, chunk_steps=5, random_steps=30, seed=0, observer=heard)
    core.run(max_steps=20)  # no weights yet: uniform random actions, version 0
    assert core.steps == heard.steps == 20 and _steps(adder.chunks) == 20  # flushed at the end
    assert {v for _, v in adder.chunks} == {0}
    assert all(np.abs(c["action"]).max() <= 1.0 for c, _ in adder.chunks)

    assert core.offer(3, weights) and not core.offer(2, weights)  # older than the offered 3
    assert core.newest_version == 3 and core.version == 0  # loaded between steps, not here
    first = len(adder.chunks)
    core.run(max_steps=60)
    assert core.version == 3 and heard.weights_loaded == [3] and core.versions_seen == [3]
    later = adder.chunks[first:]
    assert _steps(later) == 40
    # the random phase lasts 30 steps over both envs, weights or not: its chunks say version 0
    assert {v for _, v in later} == {0, 3}
    assert later[-1][1] == 3
    # each run starts fresh episodes: 20 steps in each of two envs end one 12-step episode each
    assert core.episodes == len(heard.episodes) == 2
    ends = [c for c, _ in adder.chunks if c["last"]]
    assert len(ends) == core.episodes
    assert len({c["episode_id"] for c, _ in adder.chunks}) >= core.episodes
    summary = core.summary()
    assert summary["env_steps"] == 60 and summary["policy_version"] == 3


def test_weights_that_do_not_fit_are_refused_and_the_policy_keeps_acting(core_parts):
    cfg, made, weights = core_parts
    adder, heard = ChunkList(), _Heard()
    core = ActorCore(made, cfg, adder, chunk_steps=4, seed=1, observer=heard)
    assert core.offer(1, weights)
    core.run(max_steps=4)
    bad = dict(weights)
    name = next(iter(bad))
    bad[name] = np.zeros((1, 1), np.float32)
    assert core.offer(2, bad)
    core.run(max_steps=8)
    assert heard.rejects == ["bad_shape"] and core.version == 1
    assert adder.chunks[-1][1] == 1  # the old weights acted on


def test_halt_and_stop_end_the_loop_with_every_step_in_a_chunk(core_parts):
    cfg, made, _ = core_parts
    adder = ChunkList()
    core = ActorCore(made, cfg, adder, chunk_steps=7, seed=2)
    stop = threading.Event()

    class StopAfter(ActorObserver):
        def tick(self, steps):
            if steps >= 9:
                stop.set()

    core.observer = StopAfter()
    core.run(stop)
    assert core.steps == 10 and _steps(adder.chunks) == 10  # two envs: 5 passes
    core.halt()
    core.run(max_steps=100)
    assert core.steps == 10  # halted: no more steps
    with pytest.raises(ValueError, match="random_steps"):
        ActorCore(made, cfg, adder, random_steps=-1)


def test_the_summary_counts_successes_and_touching_steps_as_the_episodes_had_them():
    from services.builder import agent_config

    made = [envs.make("pushing", seed=i, max_episode_steps=12) for i in range(2)]
    try:
        adder, heard = ChunkList(), _Heard()
        core = ActorCore(made, agent_config("tiny", "vtt", "pushing"), adder, chunk_steps=5,
                         seed=2, observer=heard)
        core.run(max_steps=60)
    finally:
        for env in made:
            env.close()
    summary = core.summary()
    assert summary["successes"] == sum(ok for _, ok in heard.episodes)
    contact = np.concatenate([c["contact"] for c, _ in adder.chunks])  # each step's observation
    assert len(contact) == 60
    assert 0.0 < summary["touching_share"] < 1.0  # the random hand touches something at times
    assert summary["touching_share"] == pytest.approx(float(np.mean(contact > 0)))
