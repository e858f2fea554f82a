"""The actor-side Policy: cached per-frame features equal a full re-encode; same actions as the
agent's actor; history padding and bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtt.agent import SlacAgent
from vtt.models.sac import actor_input
from vtt.policy import Policy


def random_obs(rng, num_envs: int) -> dict:
    return {
        "rgb": rng.integers(0, 256, (num_envs, 3, 84, 84), dtype=np.uint8),
        "wrench": (rng.standard_normal((num_envs, 6)) * 10).astype(np.float32),
    }


@pytest.mark.parametrize("fusion", ["vtt", "poe"])
def test_cached_history_equals_full_reencode(make_cfg, make_batch, fusion):
    cfg = make_cfg(fusion)
    agent = SlacAgent(cfg)
    agent.update_model(make_batch(4, cfg.seq_len, cfg.action_dim))  # weights off their init
    e, s, a_dim = 3, cfg.seq_len, cfg.action_dim
    policy = Policy(cfg, num_envs=e)
    policy.load_weights(agent.actor_weights())
    policy.reset()
    rng = np.random.default_rng(0)
    frames = [[] for _ in range(e)]  # per env: (rgb, wrench) of the current episode
    executed = [[] for _ in range(e)]  # per env: actions executed in the current episode
    agent.encoder.eval()
    for step in range(2 * s + 2):
        if step == s + 1:  # env 1 starts a new episode mid-way
            policy.reset(1)
            frames[1], executed[1] = [], []
        obs = random_obs(rng, e)
        for i in range(e):
            frames[i].append((obs["rgb"][i], obs["wrench"][i]))
        actions = policy.act(obs, explore=False)
        assert actions.shape == (e, a_dim) and actions.dtype == np.float32
        assert np.all(np.abs(actions) <= 1.0)
        if step % 3 == 0:  # env 2 runs another action than the policy's
            override = rng.uniform(-1, 1, a_dim).astype(np.float32)
            policy.observe(override, env_index=2)
            actions[2] = override
        # The reference: encode the last S frames from scratch, pad as SLAC does.
        for i in range(e):
            window = frames[i][-s:]
            window = [window[0]] * (s - len(window)) + window
            past = executed[i][-(s - 1):] if s > 1 else []
            past = [np.zeros(a_dim, np.float32)] * (s - 1 - len(past)) + past
            rgb = torch.from_numpy(np.stack([w[0] for w in window]))
            wrench = torch.from_numpy(np.stack([w[1] for w in window]))
            with torch.no_grad():
                feats = agent.encoder(rgb, wrench).feature  # (S, F)
                x = actor_input(feats[None], torch.from_numpy(np.stack(past))[None])
                expected = agent.actor(x)[0].numpy()
            torch.testing.assert_close(policy.features[i], feats, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(policy.actor_input()[i].numpy(), x[0].numpy(),
                                       rtol=1e-5, atol=1e-5)
            if not (i == 2 and step % 3 == 0):
                np.testing.assert_allclose(actions[i], expected, rtol=1e-5, atol=1e-5)
            executed[i].append(actions[i].copy())


def test_explore_samples_and_is_seeded(make_cfg):
    cfg = make_cfg()
    obs = random_obs(np.random.default_rng(1), 2)
    runs = []
    for _ in range(2):
        policy = Policy(cfg, num_envs=2, seed=7)
        runs.append(policy.act(obs, explore=True))
    np.testing.assert_array_equal(runs[0], runs[1])
    deterministic = Policy(cfg, num_envs=2).act(obs, explore=False)
    assert not np.allclose(runs[0], deterministic)


def test_policy_rejects_bad_input(make_cfg):
    cfg = make_cfg()
    policy = Policy(cfg, num_envs=2)
    with pytest.raises(ValueError, match="rgb"):
        policy.act({"rgb": np.zeros((3, 3, 84, 84), np.uint8), "wrench": np.zeros((3, 6))},
                   explore=False)
    with pytest.raises(ValueError, match="env_index"):
        policy.reset(5)
    with pytest.raises(ValueError, match="action"):
        policy.observe(np.zeros(7), env_index=0)
    weights = SlacAgent(cfg).actor_weights()
    with pytest.raises(ValueError, match="neither"):
        policy.load_weights({**weights, "critic.x": torch.zeros(1)})
    bad = dict(weights)
    bad.pop(next(iter(bad)))
    with pytest.raises(ValueError, match="encoder"):
        policy.load_weights(bad)
    other = make_cfg("vtt", fusion={"feature_dim": 8})
    with pytest.raises(ValueError):
        policy.load_weights(SlacAgent(other).actor_weights())


def test_policy_accepts_a_list_of_observations(make_cfg):
    cfg = make_cfg()
    policy = Policy(cfg, num_envs=2)
    obs = random_obs(np.random.default_rng(2), 2)
    as_list = [{"rgb": obs["rgb"][i], "wrench": obs["wrench"][i]} for i in range(2)]
    a1 = policy.act(as_list, explore=False)
    policy.reset()
    a2 = policy.act(obs, explore=False)
    np.testing.assert_array_equal(a1, a2)


def test_bf16_policy_holds_bf16_weights_and_acts_close_to_fp32(make_cfg):
    cfg = make_cfg()
    weights = SlacAgent(cfg).actor_weights()
    fp32, bf16 = Policy(cfg, num_envs=2), Policy(cfg, num_envs=2, bf16=True)
    fp32.load_weights(weights)
    bf16.load_weights(weights)
    assert all(p.dtype == torch.bfloat16 for p in bf16.encoder.parameters())
    obs = random_obs(np.random.default_rng(3), 2)
    a32, a16 = fp32.act(obs, explore=False), bf16.act(obs, explore=False)
    assert a16.dtype == np.float32
    np.testing.assert_allclose(a16, a32, atol=0.05)


def test_weight_swap_reencodes_the_history(make_cfg, make_batch):
    """After new weights arrive the cached history equals a fresh encode of the last S frames
    under the new encoder (not the old encoder's features)."""
    cfg = make_cfg("vtt")
    agent = SlacAgent(cfg)
    e, s = 2, cfg.seq_len
    policy = Policy(cfg, num_envs=e)
    policy.load_weights(agent.actor_weights())
    policy.reset()
    rng = np.random.default_rng(1)
    seen = []
    for _ in range(s + 2):  # more frames than the history holds
        obs = random_obs(rng, e)
        seen.append(obs)
        policy.act(obs, explore=True)
    for _ in range(3):  # the learner moves the encoder on
        agent.update_model(make_batch(4, cfg.seq_len, cfg.action_dim, seed=len(seen)))
    policy.load_weights(agent.actor_weights())
    rgb = torch.from_numpy(np.stack([o["rgb"] for o in seen[-s:]], axis=1))  # (E, S, ...)
    wrench = torch.from_numpy(np.stack([o["wrench"] for o in seen[-s:]], axis=1))
    agent.encoder.eval()
    with torch.no_grad():
        expected = agent.encoder(rgb, wrench).feature
    torch.testing.assert_close(policy.features, expected, rtol=1e-5, atol=1e-5)
