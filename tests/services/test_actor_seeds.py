"""A resumed actor draws new scenes: its env seeds and noise come from (seed, seed_stream)."""

from __future__ import annotations

import numpy as np
import pytest

from services.actor.actor import ActorConfig, env_seeds, noise_seed
from vtt import envs


def test_fresh_run_keeps_the_documented_seeds():
    assert env_seeds(ActorConfig(seed=3, num_envs=2)) == [3000, 3001]
    assert noise_seed(ActorConfig(seed=3)) == 3


def test_each_resume_point_gets_its_own_streams():
    fresh = env_seeds(ActorConfig(seed=0, num_envs=2))
    a = env_seeds(ActorConfig(seed=0, num_envs=2, seed_stream=2300))
    b = env_seeds(ActorConfig(seed=0, num_envs=2, seed_stream=4000))
    assert a == env_seeds(ActorConfig(seed=0, num_envs=2, seed_stream=2300))  # deterministic
    assert len({*fresh, *a, *b}) == 6
    assert a != env_seeds(ActorConfig(seed=1, num_envs=2, seed_stream=2300))
    assert noise_seed(ActorConfig(seed=0, seed_stream=2300)) != noise_seed(ActorConfig(seed=0))
    with pytest.raises(ValueError, match="seed_stream"):
        ActorConfig(seed_stream=-1)


def test_resumed_envs_start_from_other_scenes():
    def first_frames(cfg):
        out = []
        for s in env_seeds(cfg):
            env = envs.make("reach", seed=s)
            try:
                obs, _ = env.reset()
                out.append(obs["rgb"].copy())
            finally:
                env.close()
        return out

    fresh = first_frames(ActorConfig(seed=0, num_envs=2))
    resumed = first_frames(ActorConfig(seed=0, num_envs=2, seed_stream=2300))
    for f, r in zip(fresh, resumed, strict=True):
        assert not np.array_equal(f, r)
