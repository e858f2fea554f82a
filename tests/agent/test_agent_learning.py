"""The update steps learn: losses fall on fixed data."""

from __future__ import annotations

import numpy as np
import torch

from vtt.agent import SlacAgent


def test_model_loss_falls_when_overfitting_one_batch(make_cfg, make_batch):
    cfg = make_cfg(latent={"lr": 3e-3})
    agent = SlacAgent(cfg)
    batch = make_batch(4, cfg.seq_len, cfg.action_dim)
    totals = [agent.update_model(batch)["total"] for _ in range(30)]
    assert np.isfinite(totals).all()
    assert np.mean(totals[-3:]) < 0.7 * np.mean(totals[:3]), totals


def test_model_loss_falls_at_the_default_lr(make_cfg, make_batch):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    batch = make_batch(4, cfg.seq_len, cfg.action_dim, seed=1)
    first = agent.update_model(batch)
    for _ in range(20):
        last = agent.update_model(batch)
    assert last["image"] < first["image"]
    assert last["total"] < first["total"]


def test_critic_loss_falls_on_a_fixed_latent_batch(make_cfg):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    g = torch.Generator().manual_seed(0)
    n, z_dim = 64, agent.latent.z_dim
    x_dim = agent.actor.net[0].in_features
    z = torch.randn(n, z_dim, generator=g)
    next_z = torch.randn(n, z_dim, generator=g)
    action = torch.rand(n, cfg.action_dim, generator=g) * 2 - 1
    next_x = torch.randn(n, x_dim, generator=g)
    reward = torch.randn(n, 1, generator=g)
    done = (torch.rand(n, 1, generator=g) < 0.1).float()
    losses = []
    for _ in range(150):
        losses.append(agent.update_critic(z, next_z, action, next_x, reward, done)["critic"].item())
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5]), losses


def test_sac_and_iteration_return_finite_floats(make_cfg, make_batch):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    out = agent.iteration(
        make_batch(4, cfg.seq_len, cfg.action_dim, seed=0),
        make_batch(8, cfg.seq_len, cfg.action_dim, seed=1),
        make_batch(4, cfg.seq_len, cfg.action_dim, seed=2),
    )
    assert all(isinstance(v, float) and np.isfinite(v) for v in out.values())
    for key in ("model/total", "sac/critic", "sac/actor", "alignment/align", "time/sac_s"):
        assert key in out
    assert agent.steps == {"model": 1, "sac": 1, "alignment": 1}


def test_bf16_autocast_iteration_runs(make_cfg, make_batch):
    cfg = make_cfg(bf16=True)
    agent = SlacAgent(cfg)
    out = agent.iteration(
        make_batch(4, cfg.seq_len, cfg.action_dim), make_batch(8, cfg.seq_len, cfg.action_dim),
        make_batch(4, cfg.seq_len, cfg.action_dim, seed=5),
    )
    assert all(np.isfinite(v) for v in out.values())
    assert all(p.dtype == torch.float32 for p in agent.encoder.parameters())
