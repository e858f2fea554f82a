"""A resumed actor draws new scenes: its env seeds and noise come from (seed, seed_stream)."""

from __future__ import annotations

import numpy as np
import pytest

from vtt import envs
from vtt.acting import env_seeds, noise_seed


def test_fresh_run_keeps_the_documented_seeds():
    assert env_seeds(3, 2) == [3000, 3001]
    assert noise_seed(3) == 3


def test_each_resume_point_gets_its_own_streams():
    fresh = env_seeds(0, 2)
    a = env_seeds(0, 2, seed_stream=2300)
    b = env_seeds(0, 2, seed_stream=4000)
    assert a == env_seeds(0, 2, seed_stream=2300)  # deterministic
    assert len({*fresh, *a, *b}) == 6
    assert a != env_seeds(1, 2, seed_stream=2300)
    assert noise_seed(0, seed_stream=2300) != noise_seed(0)
    with pytest.raises(ValueError, match="seed_stream"):
        env_seeds(0, 2, seed_stream=-1)
    with pytest.raises(ValueError, match="seed_stream"):
        noise_seed(0, seed_stream=-1)


def test_resumed_envs_start_from_other_scenes():
    def first_frames(seed_stream):
        out = []
        for s in env_seeds(0, 2, seed_stream):
            env = envs.make("reach", seed=s)
            try:
                obs, _ = env.reset()
                out.append(obs["rgb"].copy())
            finally:
                env.close()
        return out

    fresh = first_frames(0)
    resumed = first_frames(2300)
    for f, r in zip(fresh, resumed, strict=True):
        assert not np.array_equal(f, r)
