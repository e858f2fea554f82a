"""The demonstrations' BC term (`sac.bc_weight`): off by default and without demonstration
windows; on, it pulls the actor's mean action toward the demonstrated actions of the SAC
batch's last DEMO_WINDOWS windows only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.agent.conftest import tiny_config
from vtt.agent import SlacAgent, random_batch
from vtt.models.sac import actor_inputs_of_window
from vtt.spec import DEMO_WINDOWS

TARGET = np.array([0.6, -0.4, 0.2], np.float32)


def _batch(seed: int, n_demo: int) -> dict:
    """16 windows; the last action of the last n_demo windows is TARGET."""
    b = random_batch(16, 3, 3, seed=seed)
    if n_demo:
        b["action"][-n_demo:, -1] = TARGET
        b[DEMO_WINDOWS] = n_demo
    return b


def _mean_action(agent: SlacAgent, batch: dict) -> torch.Tensor:
    with torch.no_grad():
        features, _, _ = agent._latent_states(agent.to_device(batch))
        x, _ = actor_inputs_of_window(features, agent.to_device(batch)["action"])
        return agent.actor(x)


def test_off_by_default_and_without_demonstrations():
    assert tiny_config().sac.bc_weight == 0.0
    assert "bc" not in SlacAgent(tiny_config()).update_sac(_batch(0, n_demo=4))
    on = SlacAgent(tiny_config(sac={"bc_weight": 1.0}))
    assert "bc" not in on.update_sac(_batch(1, n_demo=0))
    with pytest.raises(ValueError, match="sac.bc_weight must be >= 0"):
        SlacAgent(tiny_config(sac={"bc_weight": -0.5}))


def test_the_term_pulls_the_demo_rows_toward_the_demonstrated_action():
    agent = SlacAgent(tiny_config(sac={"bc_weight": 10.0}))
    probe = _batch(999, n_demo=16)
    before = (_mean_action(agent, probe) - torch.from_numpy(TARGET)).pow(2).sum(-1).mean()
    first = agent.update_sac(_batch(0, n_demo=8))["bc"]
    assert first == pytest.approx(float(before), rel=0.5)  # the same error, on other frames
    for k in range(1, 150):
        last = agent.update_sac(_batch(k, n_demo=8))["bc"]
    after = (_mean_action(agent, probe) - torch.from_numpy(TARGET)).pow(2).sum(-1).mean()
    assert last < 0.2 * first and float(after) < 0.2 * float(before)


def test_only_the_demo_rows_are_imitated():
    """Online rows whose last action is TARGET are not pulled: the term sees the last
    DEMO_WINDOWS rows only."""
    agent = SlacAgent(tiny_config(sac={"bc_weight": 10.0}))
    b = _batch(0, n_demo=2)
    b["action"][:, -1] = -TARGET  # every window's last action, the demo rows' too...
    b["action"][-2:, -1] = TARGET  # ...but the demonstrations'
    got = agent.update_sac(b)["bc"]
    want = (_mean_action(SlacAgent(tiny_config(sac={"bc_weight": 10.0})), b)[-2:]
            - torch.from_numpy(TARGET)).pow(2).sum(-1).mean()
    assert got == pytest.approx(float(want), rel=1e-4)
