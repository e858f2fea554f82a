"""Touch curiosity (after Rajeswar et al., CoRL 2021, haptics-based curiosity): a forward model
predicts the wrench the agent will feel at t+1 from the latent state z_t and the action a_t;
the surprise of the wrench it then feels is an intrinsic reward for SAC.

    touch = TouchPredictor(z_dim, action_dim, hidden)
    error = touch.error(z, action, next_wrench)          # (B, 1): one forward
    reward_bonus = touch.clipped(error)                  # no gradient
    loss = error.mean()                                  # its own Adam step

The wrench is divided by the fusion's `wrench_scale` (as the encoder's tactile input is), and
the surprise is the mean squared prediction error over its 6 axes, clipped at `clip`: large
where contact comes unexpectedly (a push that meets the block, a grasp that closes on the
handle), falling as the predictor learns what touch follows what. The latent model and the
encoder are not changed by it: z is detached, and the predictor has its own optimiser.
"""

from __future__ import annotations

import torch
from torch import nn

from vtt.models.layers import build_mlp, init_weights


class TouchPredictor(nn.Module):
    def __init__(self, z_dim: int, action_dim: int, hidden: int = 256, wrench_dim: int = 6,
                 wrench_scale: float = 50.0, clip: float = 5.0):
        super().__init__()
        self.net = build_mlp(z_dim + action_dim, wrench_dim, (hidden, hidden))
        self.net.apply(init_weights)
        self.wrench_scale = float(wrench_scale)
        self.clip = float(clip)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The predicted next wrench (scaled), (B, 6)."""
        return self.net(torch.cat([z, action], dim=-1))

    def error(self, z, action, next_wrench) -> torch.Tensor:
        """Mean squared error of the scaled next wrench, (B, 1), with the predictor's graph."""
        target = next_wrench / self.wrench_scale
        return (self(z.detach(), action) - target).pow(2).mean(dim=-1, keepdim=True)

    def clipped(self, error: torch.Tensor) -> torch.Tensor:
        """The surprise of an `error`: detached and clipped at `clip`."""
        return error.detach().clamp(max=self.clip)

    @torch.no_grad()
    def surprise(self, z: torch.Tensor, action: torch.Tensor,
                 next_wrench: torch.Tensor) -> torch.Tensor:
        return self.clipped(self.error(z, action, next_wrench))
