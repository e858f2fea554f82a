"""Touch curiosity: off by default (no predictor, no intrinsic reward); on, the SAC step's
intrinsic reward is the surprise of the wrench felt, high for a wrench the predictor has not
learned to expect and falling as it learns; checkpoints round-trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.agent.conftest import tiny_config
from vtt.agent import SlacAgent, random_batch


def _quiet_batch(seed: int, wrench_z: float = 0.0) -> dict:
    """A SAC batch whose wrenches are all zero but the last frame's z force (N)."""
    b = random_batch(16, 3, 3, seed=seed)
    b["wrench"][:] = 0.0
    b["wrench"][:, -1, 2] = wrench_z
    return b


def test_off_by_default_nothing_is_built_or_logged():
    agent = SlacAgent(tiny_config())
    assert agent.touch is None and "touch" not in agent.networks
    assert "optim_touch" not in agent.optimisers
    losses = agent.update_sac(random_batch(8, 3, 3, seed=1))
    assert "intrinsic" not in losses and "touch" not in losses


def test_the_intrinsic_reward_rises_on_a_surprising_wrench_and_falls_as_it_is_learned():
    agent = SlacAgent(tiny_config(curiosity={"scale": 0.5}))
    assert agent.touch is not None
    for k in range(150):  # the predictor learns that no force follows
        agent.update_sac(_quiet_batch(k))
    calm = agent.update_sac(_quiet_batch(1000))["intrinsic"]
    bumped = agent.update_sac(_quiet_batch(1001, wrench_z=-40.0))["intrinsic"]
    assert calm < 0.01 and bumped > 10 * calm and bumped == pytest.approx(0.5 * 0.64 / 6, rel=0.3)
    for k in range(300):  # the bump, every time: no longer a surprise
        agent.update_sac(_quiet_batch(2000 + k, wrench_z=-40.0))
    assert agent.update_sac(_quiet_batch(5000, wrench_z=-40.0))["intrinsic"] < 0.5 * bumped


def test_a_curious_agent_checkpoint_round_trips():
    cfg = tiny_config(curiosity={"scale": 0.1})
    agent = SlacAgent(cfg)
    agent.update_sac(random_batch(8, 3, 3, seed=2))
    again = SlacAgent(cfg)
    again.load_state_dict(agent.state_dict())
    for a, b in zip(agent.touch.parameters(), again.touch.parameters(), strict=True):
        assert torch.equal(a, b)
    z = torch.zeros(4, agent.latent.z_dim)
    act = torch.zeros(4, 3)
    w = torch.from_numpy(np.full((4, 6), 5.0, np.float32))
    assert torch.equal(agent.touch.surprise(z, act, w), again.touch.surprise(z, act, w))
    with pytest.raises(ValueError, match="curiosity.scale must be >= 0"):
        SlacAgent(tiny_config(curiosity={"scale": -1.0}))
