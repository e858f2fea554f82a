"""Constructed cases for the guard's tests: a tiny VTT whose alignment head is fitted (a few
hundred Adam steps, the agent's BCE) on given frames, and a policy that acts a constant action."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from vtt import models
from vtt.config import preset
from vtt.models.sac import TanhGaussianActor


def tiny_config(fusion: str = "vtt"):
    cfg = preset("tiny", device="cpu")
    cfg.fusion.name = fusion
    cfg.bf16 = False
    return cfg


def fit_alignment(cfg, rgb: np.ndarray, wrench: np.ndarray, group: np.ndarray,
                  steps: int = 200, seed: int = 0) -> dict:
    """Encoder weights whose alignment head tells (rgb[i], wrench[i]) (aligned) from
    (rgb[i], wrench[j]) with group[i] != group[j] (misaligned)."""
    torch.manual_seed(seed)
    enc = models.make_encoder(cfg.fusion)
    opt = torch.optim.Adam(enc.parameters(), lr=3e-3)
    rgb_t, wrench_t = torch.from_numpy(rgb), torch.from_numpy(wrench.astype(np.float32))
    g = np.asarray(group)
    i, j = np.nonzero(g[:, None] != g[None, :])
    rng = np.random.default_rng(seed)
    n = len(rgb)
    for _ in range(steps):
        pick = rng.integers(0, len(i), n)
        images = torch.cat([rgb_t, rgb_t[i[pick]]])
        wrenches = torch.cat([wrench_t, wrench_t[j[pick]]])
        label = torch.cat([torch.ones(n), torch.zeros(n)])
        loss = F.binary_cross_entropy_with_logits(enc(images, wrenches).align_logit, label)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return {f"encoder.{k}": v.detach().clone() for k, v in enc.state_dict().items()}


def constant_actor(cfg, action) -> dict:
    """Actor weights whose mean action is `action` (tanh of a bias) whatever the input."""
    s, f, a = cfg.seq_len, cfg.fusion.feature_dim, cfg.action_dim
    actor = TanhGaussianActor(s * f + (s - 1) * a, a, cfg.sac.hidden)
    last = actor.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[:a] = torch.atanh(torch.as_tensor(action, dtype=torch.float32).clamp(-0.995,
                                                                                         0.995))
    return {f"actor.{k}": v.detach().clone() for k, v in actor.state_dict().items()}
