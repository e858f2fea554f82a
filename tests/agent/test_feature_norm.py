"""The fusion feature norm: batch statistics in the model step only, running ones elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.agent.conftest import tiny_config
from vtt.agent import SlacAgent, random_batch
from vtt.models.feature_norm import FeatureNorm
from vtt.policy import Policy


def test_the_first_update_sets_the_statistics_and_every_call_uses_them():
    norm = FeatureNorm(4)
    x = torch.randn(256, 4) * torch.tensor([0.1, 1.0, 5.0, 100.0]) + 3.0
    with norm.updating():
        y = norm(x)
    # the first batch sets the running statistics (not a 10% step from (0, 1)) ...
    torch.testing.assert_close(norm.running_mean, x.mean(0))
    torch.testing.assert_close(norm.running_var, x.var(0), rtol=1e-4, atol=1e-9)
    assert int(norm.updates) == 1
    # ... so that batch comes out standardised
    torch.testing.assert_close(y.mean(0), torch.zeros(4), atol=1e-4, rtol=0)
    torch.testing.assert_close(y.std(0), torch.ones(4), atol=1e-3, rtol=0)
    # outside the block: the same map, and nothing is tracked
    before = norm.running_mean.clone()
    assert torch.equal(norm(x), y)
    assert torch.equal(norm.running_mean, before) and int(norm.updates) == 1


def test_no_gradient_flows_through_the_statistics():
    """The gradient is that of a fixed affine map: d y_i / d x_i = 1 / sqrt(var + eps)."""
    norm = FeatureNorm(2)
    with norm.updating():
        norm(torch.randn(32, 2))
    x = torch.randn(32, 2, requires_grad=True)
    with norm.updating():
        norm(x).sum().backward()
    expected = torch.rsqrt(norm.running_var + norm.eps).expand(32, 2)
    torch.testing.assert_close(x.grad, expected)


def test_running_statistics_follow_later_batches_with_momentum():
    norm = FeatureNorm(2, momentum=0.5)
    with norm.updating():
        norm(torch.zeros(8, 2))
        norm(torch.full((8, 2), 2.0) + torch.randn(8, 2) * 1e-3)
    torch.testing.assert_close(norm.running_mean, torch.ones(2), atol=1e-3, rtol=0)


def test_statistics_stay_float32_in_a_bfloat16_module():
    norm = FeatureNorm(3)
    with norm.updating():
        norm(torch.randn(16, 3) + 1.0)
    mean = norm.running_mean.clone()
    norm.to(torch.bfloat16)
    assert norm.running_mean.dtype == torch.float32 and torch.equal(norm.running_mean, mean)
    assert norm(torch.randn(4, 3).bfloat16()).dtype == torch.float32


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="dim"):
        FeatureNorm(0)
    with pytest.raises(ValueError, match="momentum"):
        FeatureNorm(4, momentum=0.0)


@pytest.mark.parametrize("fusion", ["vtt", "concat", "poe", "mult"])
def test_only_the_model_step_moves_the_statistics_and_the_policy_sees_the_same_map(fusion):
    cfg = tiny_config(fusion)
    agent = SlacAgent(cfg)
    norm = agent.encoder.feature_norm
    assert norm is not None
    batch = random_batch(4, cfg.seq_len, cfg.action_dim, seed=1)
    agent.update_sac(batch)
    assert int(norm.updates) == 0
    agent.update_model(batch)
    assert int(norm.updates) == 1
    stats = norm.running_mean.clone()
    agent.update_sac(batch)
    agent.update_alignment(batch)
    assert int(norm.updates) == 1 and torch.equal(norm.running_mean, stats)

    # The actor-side policy gets the statistics with the weights and computes the same feature.
    policy = Policy(cfg, num_envs=2)
    policy.load_weights(agent.actor_weights())
    torch.testing.assert_close(policy.encoder.feature_norm.running_mean, stats)
    rgb = batch["rgb"][:2, 0]
    wrench = batch["wrench"][:2, 0]
    agent.encoder.eval()  # PoE: the fused mean, as the policy's eval-mode encoder
    with torch.no_grad():
        expected = agent.encode(torch.from_numpy(rgb), torch.from_numpy(wrench)).feature
    policy.act({"rgb": rgb, "wrench": wrench}, explore=False)
    torch.testing.assert_close(policy.features[:, -1], expected, rtol=1e-4, atol=1e-4)


def test_feature_norm_can_be_switched_off():
    cfg = tiny_config(fusion={"feature_norm": False})
    agent = SlacAgent(cfg)
    assert agent.encoder.feature_norm is None
    agent.update_model(random_batch(2, cfg.seq_len, cfg.action_dim))
    assert not any("feature_norm" in k for k in agent.actor_weights())


def test_normalised_features_make_the_posterior_depend_on_the_frame():
    """What the norm is for: two frames that differ in a small patch give features whose
    difference is of the order of one after a model step, not ~1% of the feature."""
    cfg = tiny_config()
    agent = SlacAgent(cfg)
    rng = np.random.default_rng(0)
    batch = random_batch(8, cfg.seq_len, cfg.action_dim, seed=rng)
    base = np.full((3, 84, 84), 120, np.uint8)
    frames = np.repeat(base[None, None], 8 * (cfg.seq_len + 1), 0).reshape(batch["rgb"].shape)
    for i in range(8):  # a small bright square at a different place in every window
        frames[i, :, :, 10 + 6 * i: 16 + 6 * i, 40:46] = 255
    batch["rgb"] = np.ascontiguousarray(frames)
    agent.update_model(batch)
    with torch.no_grad():
        f = agent.encode(torch.from_numpy(frames[:, 0]), torch.from_numpy(batch["wrench"][:, 0]))
    spread = f.feature.std(0).mean().item()
    assert spread > 0.3, spread


def test_a_checkpoint_without_the_statistics_is_refused_clearly():
    """Checkpoints written before the feature norm existed lack its buffers."""
    cfg = tiny_config()
    state = SlacAgent(cfg).state_dict()
    state["encoder"] = {k: v for k, v in state["encoder"].items() if "feature_norm" not in k}
    with pytest.raises(ValueError, match="checkpoint's encoder does not fit"):
        SlacAgent(cfg).load_state_dict(state)


def test_a_config_saved_before_the_norm_existed_builds_an_encoder_without_it():
    from vtt.config import from_dict, to_dict

    data = to_dict(tiny_config())
    del data["fusion"]["feature_norm"]
    assert from_dict(data).fusion.feature_norm is False
    assert from_dict(to_dict(tiny_config())).fusion.feature_norm is True


def test_the_configured_momentum_reaches_the_norm_and_travels_with_the_config():
    from vtt.config import from_dict, to_dict

    agent = SlacAgent(tiny_config(fusion={"feature_norm_momentum": 0.25}))
    assert agent.encoder.feature_norm.momentum == 0.25
    data = to_dict(tiny_config(fusion={"feature_norm_momentum": 0.25}))
    assert from_dict(data).fusion.feature_norm_momentum == 0.25
    del data["fusion"]["feature_norm_momentum"]
    assert from_dict(data).fusion.feature_norm_momentum == 0.1  # older runs: the default
    with pytest.raises(ValueError, match="momentum"):
        SlacAgent(tiny_config(fusion={"feature_norm_momentum": 0.0}))


def test_the_clip_bounds_the_normalised_feature_and_passes_no_gradient_past_it():
    norm = FeatureNorm(2, clip=3.0)
    with norm.updating():
        norm(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, var 2
    x = torch.tensor([[1.0, 1000.0], [1.0, -1000.0]], requires_grad=True)
    out = norm(x)
    assert torch.equal(out[:, 1], torch.tensor([3.0, -3.0])) and torch.all(out[:, 0] == 0)
    out.sum().backward()
    assert torch.all(x.grad[:, 1] == 0) and torch.all(x.grad[:, 0] > 0)
    unclipped = FeatureNorm(2)
    unclipped.load_state_dict(norm.state_dict())
    assert torch.allclose(unclipped(x), (x - 1.0) / (2.0 + 1e-6) ** 0.5)  # no clip: linear
    with pytest.raises(ValueError, match="clip"):
        FeatureNorm(2, clip=0.0)


def test_the_configured_clip_reaches_the_norm_and_older_configs_have_none():
    from vtt.config import from_dict, to_dict

    assert SlacAgent(tiny_config()).encoder.feature_norm.clip == 10.0
    data = to_dict(tiny_config())
    del data["fusion"]["feature_norm_clip"]
    cfg = from_dict(data)
    assert cfg.fusion.feature_norm_clip is None
    assert SlacAgent(cfg).encoder.feature_norm.clip is None
