"""Soft actor-critic networks of SLAC: a tanh-Gaussian actor on frame features and a twin critic
on the latent state.

The actor sees what an actor process can compute without the latent model: the fusion features of
the last S frames and the S-1 actions between them, flattened as [f_1..f_S, a_1..a_{S-1}]
(`actor_input`). The critic sees the latent state z = [z1, z2] and the action.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from vtt.models.layers import build_mlp, init_weights

LOG_2PI = math.log(2.0 * math.pi)


def actor_input(features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Flatten features (N, S, F) and actions (N, S-1, A) into the actor's input (N, S*F + (S-1)*A)."""
    n = features.shape[0]
    return torch.cat([features.reshape(n, -1), actions.reshape(n, -1)], dim=-1)


def actor_inputs_of_window(
    features: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Actor inputs at the last two steps of windows of S+1 frames.

    features (N, S+1, F), actions (N, S, A) -> (x_t from frames 0..S-1 and actions 0..S-2,
    x_{t+1} from frames 1..S and actions 1..S-1).
    """
    return (
        actor_input(features[:, :-1], actions[:, :-1]),
        actor_input(features[:, 1:], actions[:, 1:]),
    )


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, in place."""
    with torch.no_grad():
        t_params = list(target.parameters())
        s_params = list(source.parameters())
        torch._foreach_lerp_(t_params, s_params, tau)


class TanhGaussianActor(nn.Module):
    """pi(a | x) = tanh(N(mu(x), sigma(x))); 2x`hidden` ReLU MLP, log-std clamped to [-20, 2]."""

    def __init__(self, in_dim: int, action_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.net = build_mlp(in_dim, 2 * action_dim, (hidden, hidden), activation=nn.ReLU)
        self.apply(init_weights)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mu(x))."""
        mean = torch.chunk(self.net(x), 2, dim=-1)[0]
        return torch.tanh(mean)

    def sample(
        self, x: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample and its log-probability (N, 1), tanh-corrected."""
        mean, log_std = torch.chunk(self.net(x), 2, dim=-1)
        log_std = log_std.clamp(-20.0, 2.0)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        action = torch.tanh(mean + noise * log_std.exp())
        gaussian_log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1, keepdim=True)
        log_pi = gaussian_log_prob - torch.log(1.0 - action.pow(2) + 1e-6).sum(-1, keepdim=True)
        return action, log_pi


class TwinQ(nn.Module):
    """Q1(z, a), Q2(z, a): two 2x`hidden` ReLU MLPs on [z1, z2, a]."""

    def __init__(self, z_dim: int, action_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.q1 = build_mlp(z_dim + action_dim, 1, (hidden, hidden), activation=nn.ReLU)
        self.q2 = build_mlp(z_dim + action_dim, 1, (hidden, hidden), activation=nn.ReLU)
        self.apply(init_weights)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([z, action], dim=-1)
        return self.q1(x), self.q2(x)
