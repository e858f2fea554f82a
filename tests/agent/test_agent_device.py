"""Device handling that can be checked without a GPU: the Policy on an explicit device acts as
the default one, and a checkpoint whose generator state came from another device kind loads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtt.agent import SlacAgent
from vtt.policy import Policy


def _obs(rng, e):
    return {"rgb": rng.integers(0, 256, (e, 3, 84, 84), dtype=np.uint8),
            "wrench": (rng.standard_normal((e, 6)) * 10).astype(np.float32)}


def test_policy_on_an_explicit_cpu_device_acts_as_the_default(make_cfg):
    cfg = make_cfg()
    default, explicit = Policy(cfg, num_envs=2, seed=3), Policy(cfg, num_envs=2, seed=3,
                                                                device="cpu")
    assert explicit.device == torch.device("cpu") and explicit.features.device.type == "cpu"
    rng = np.random.default_rng(0)
    for step in range(4):
        obs = _obs(rng, 2)
        a, b = default.act(obs, explore=True), explicit.act(obs, explore=True)
        assert isinstance(b, np.ndarray) and b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
        if step == 1:
            default.observe(np.zeros(cfg.action_dim, np.float32), env_index=0)
            explicit.observe(np.zeros(cfg.action_dim, np.float32), env_index=0)


def test_policy_refuses_cuda_without_cuda(make_cfg):
    if torch.cuda.is_available():
        pytest.skip("CUDA is here")
    with pytest.raises(ValueError, match="CUDA is not available"):
        Policy(make_cfg(), device="cuda")


def test_a_generator_state_of_another_device_kind_is_reseeded(cfg, batch):
    agent = SlacAgent(cfg)
    agent.update_model(batch)
    state = agent.state_dict()
    # a CUDA generator's state is 16 bytes (seed, offset); a CPU one's 5056
    state["generator"] = torch.zeros(16, dtype=torch.uint8)
    other = SlacAgent(cfg)
    with pytest.warns(UserWarning, match="another device kind"):
        other.load_state_dict(state)
    assert other.steps == agent.steps
    other.update_model(batch)  # the reseeded generator samples
