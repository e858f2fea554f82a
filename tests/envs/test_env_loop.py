"""vtt.env_loop.EnvLoop on real reach envs: the same steps as by hand, each episode's figures,
the end rules, idle slots."""

from __future__ import annotations

import numpy as np
import pytest

from vtt import envs
from vtt.env_loop import EnvLoop
from vtt.envs.worker import ProcessEnv


def test_the_loop_steps_each_slot_as_its_env_by_hand_and_sums_the_episode():
    loop = EnvLoop([envs.make("reach", seed=3), ProcessEnv("reach", seed=4)], max_steps=4)
    by_hand = [envs.make("reach", seed=3), envs.make("reach", seed=4)]
    rng = np.random.default_rng(0)
    try:
        for slot, env in enumerate(by_hand):
            obs, _ = loop.reset(slot, seed=10 + slot)
            ref, _ = env.reset(seed=10 + slot)
            np.testing.assert_array_equal(obs["rgb"], ref["rgb"])
        returns = [0.0, 0.0]
        for step in range(1, 5):
            actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
            out = loop.step(actions)
            assert [t.slot for t in out] == [0, 1]
            for t, env in zip(out, by_hand, strict=True):
                obs, reward, terminated, truncated, info = env.step(actions[t.slot])
                returns[t.slot] += float(reward)
                np.testing.assert_array_equal(t.obs["rgb"], obs["rgb"])
                np.testing.assert_array_equal(loop.obs[t.slot]["wrench"], obs["wrench"])
                assert (t.reward, t.terminated, t.truncated) == (reward, terminated, truncated)
                assert t.episode_steps == step and t.episode_return == pytest.approx(
                    returns[t.slot], abs=0.0)
                # max_steps=4 ends the episode at the fourth step, whatever the env says
                assert t.ended == (terminated or truncated or step == 4)
        assert loop.steps == 8
    finally:
        loop.close()
        for env in by_hand:
            env.close()


def test_an_idle_slot_is_not_stepped_and_keeps_its_last_observation():
    loop = EnvLoop([envs.make("reach", seed=0), envs.make("reach", seed=1)])
    try:
        loop.reset(0, seed=0)
        last, _ = loop.reset(1, seed=1)
        loop.idle(1)
        out = loop.step([np.zeros(3, np.float32), None])  # the idle slot's action is unused
        assert [t.slot for t in out] == [0] and loop.steps == 1
        assert loop.obs[1] is last and loop.episode_steps[1] == 0
        loop.reset(1, seed=1)
        assert [t.slot for t in loop.step([np.zeros(3, np.float32)] * 2)] == [0, 1]
        assert loop.episode_steps == [2, 1]
    finally:
        loop.close()


def test_an_expert_episode_ends_in_success_and_a_reset_starts_the_figures_again():
    env = envs.make("reach", seed=2)
    loop = EnvLoop([env])
    try:
        loop.reset(0, seed=2)
        for _ in range(env.max_episode_steps):
            (t,) = loop.step([env.expert_action()])
            if t.ended:
                break
        assert t.ended and t.terminated and t.success
        assert t.episode_steps < env.max_episode_steps
        loop.reset(0, seed=3)
        assert (loop.episode_return[0], loop.episode_steps[0], loop.success[0]) == (0.0, 0, False)
    finally:
        loop.close()


def test_an_empty_loop_is_refused():
    with pytest.raises(ValueError, match="at least one env"):
        EnvLoop([])
