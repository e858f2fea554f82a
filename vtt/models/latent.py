"""The SLAC sequential latent variable model (Lee et al. 2020), fed by a fusion encoder's features.

Latent state z_t = [z1_t (32), z2_t (256)]. With f_t the fusion feature of frame t and a_t the
action taken at frame t (t = 0..S-1 for S+1 frames):

    prior       p(z1_0) = N(0, I)                      p(z2_0 | z1_0)
                p(z1_t | z2_{t-1}, a_{t-1})            p(z2_t | z1_t, z2_{t-1}, a_{t-1})
    posterior   q(z1_0 | f_0)                          q(z2_0 | z1_0)        = p(z2_0 | z1_0)
                q(z1_t | f_t, z2_{t-1}, a_{t-1})       q(z2_t | z1_t, ...)   = p(z2_t | z1_t, ...)
    decoder     p(x_t | z_t) = N(D(z_t), 0.1 I)
    reward      p(r_t | z_t, a_t, z_{t+1})

The ELBO terms are computed in `calculate_loss`, top to bottom: KL(q(z1) || p(z1)) summed over
time (the z2 posterior is the prior, so its KL vanishes), the image NLL and the reward NLL
(terminal steps included: the reference masks them, which hides every success bonus). Steps
that pad a window before its episode's reset frame are masked out of all three. The z1 prior at t is evaluated at
the posterior's sample z2_{t-1}, as in slac.pytorch. Losses are means over the batch and sums
over time and dimensions (the reference's scaling).

The fusion encoder is not part of this module: the agent owns it, so actors can get the encoder
alone. This module consumes its features (B, S+1, F).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from vtt.models.layers import build_mlp, init_weights

LOG_2PI = math.log(2.0 * math.pi)


def leaky_relu() -> nn.Module:
    return nn.LeakyReLU(0.2)


def rsample(
    mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Reparameterised sample mean + std * eps, eps ~ N(0, I) drawn from `generator`."""
    eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return mean + eps * std


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Elementwise -log N(x; mean, std^2)."""
    noise = (x - mean) / (std + 1e-8)
    return 0.5 * noise.pow(2) + std.log() + 0.5 * LOG_2PI


def kl_divergence(
    q_mean: torch.Tensor, q_std: torch.Tensor, p_mean: torch.Tensor, p_std: torch.Tensor
) -> torch.Tensor:
    """Elementwise KL(N(q_mean, q_std^2) || N(p_mean, p_std^2))."""
    var_ratio = (q_std / p_std).pow(2)
    t1 = ((q_mean - p_mean) / p_std).pow(2)
    return 0.5 * (var_ratio + t1 - 1.0 - var_ratio.log())


class Gaussian(nn.Module):
    """Diagonal Gaussian with state-dependent std: 2x`hidden` LeakyReLU MLP -> (mean, std)."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.net = build_mlp(in_dim, 2 * out_dim, (hidden, hidden), activation=leaky_relu)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, std = torch.chunk(self.net(x), 2, dim=-1)
        return mean, F.softplus(std) + 1e-5


class ImageDecoder(nn.Module):
    """p(x_t | z_t): transposed convs from z (1x1) to a 3x84x84 mean; fixed std."""

    def __init__(self, z_dim: int, channels: int = 256, std: float = math.sqrt(0.1)) -> None:
        super().__init__()
        c = channels
        self.net = nn.Sequential(
            nn.ConvTranspose2d(z_dim, c, 5),  # 1 -> 5
            leaky_relu(),
            nn.ConvTranspose2d(c, c // 2, 3, 2, 1, 1),  # 5 -> 10
            leaky_relu(),
            nn.ConvTranspose2d(c // 2, c // 4, 4, 2, 1, 1),  # 10 -> 21
            leaky_relu(),
            nn.ConvTranspose2d(c // 4, c // 8, 3, 2, 1, 1),  # 21 -> 42
            leaky_relu(),
            nn.ConvTranspose2d(c // 8, 3, 3, 2, 1, 1),  # 42 -> 84
        )
        self.std = std

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """z (..., Z) -> image mean (..., 3, 84, 84), channels-last in memory.

        The same layers as `self.net`, computed faster on the CPU (measured, bf16 and fp32):
        the first transposed conv sees a 1x1 input, so it is a Linear from z to its (5, 5, c)
        output (oneDNN's transposed conv is slow at that shape); the others compute their bias
        gradient apart (`_conv_transpose`); the LeakyReLUs run in place.
        """
        lead = z.shape[:-1]
        first = self.net[0]
        w = first.weight  # (Z, c, k, k)
        k = w.shape[-1]
        rows = w.permute(2, 3, 1, 0).reshape(-1, w.shape[0])  # (k*k*c, Z): output (i, j, ch)
        x = F.linear(z.reshape(-1, z.shape[-1]), rows, first.bias.repeat(k * k))
        x = x.view(-1, k, k, w.shape[1]).permute(0, 3, 1, 2)  # (N, c, k, k), channels-last
        for layer in self.net[1:]:
            if isinstance(layer, nn.ConvTranspose2d):
                x = _conv_transpose(layer, x)
            else:
                x = F.leaky_relu(x, layer.negative_slope, inplace=True)
        return x.reshape(*lead, *x.shape[1:])


class _ConvTranspose2d(torch.autograd.Function):
    """F.conv_transpose2d whose bias gradient is a plain sum over (N, H, W): oneDNN computes
    it inside its weight-gradient kernel, which then takes about twice as long (measured)."""

    @staticmethod
    def forward(ctx, x, weight, bias, stride, padding, output_padding):
        ctx.save_for_backward(x, weight)
        ctx.conv = (stride, padding, output_padding)
        ctx.has_bias = bias is not None
        return F.conv_transpose2d(x, weight, bias, stride, padding, output_padding)

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        stride, padding, output_padding = ctx.conv
        need_x, need_w, need_b = ctx.needs_input_grad[:3]
        grad_x, grad_w, _ = torch.ops.aten.convolution_backward(
            grad, x, weight, None, stride, padding, (1, 1), True, output_padding, 1,
            (need_x, need_w, False),
        )
        grad_b = grad.sum((0, 2, 3)) if need_b and ctx.has_bias else None
        return grad_x, grad_w, grad_b, None, None, None


def _conv_transpose(layer: nn.ConvTranspose2d, x: torch.Tensor) -> torch.Tensor:
    """`layer(x)` through `_ConvTranspose2d`, with autocast's casts done here (a custom
    autograd function is not autocast itself)."""
    weight, bias = layer.weight, layer.bias
    device = x.device.type
    if torch.is_autocast_enabled(device):
        dtype = torch.get_autocast_dtype(device)
        x, weight = x.to(dtype), weight.to(dtype)
        bias = None if bias is None else bias.to(dtype)
    return _ConvTranspose2d.apply(
        x, weight, bias, layer.stride, layer.padding, layer.output_padding
    )


class LatentModel(nn.Module):
    """Priors, posteriors, decoder and reward model of SLAC over fusion features."""

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        z1_dim: int = 32,
        z2_dim: int = 256,
        hidden: int = 256,
        decoder_channels: int = 256,
        image_std: float = math.sqrt(0.1),
    ) -> None:
        super().__init__()
        self.z1_dim, self.z2_dim = z1_dim, z2_dim
        # p(z2_0 | z1_0), shared as q(z2_0 | z1_0)
        self.z2_init = Gaussian(z1_dim, z2_dim, hidden)
        # p(z1_t | z2_{t-1}, a_{t-1})
        self.z1_prior = Gaussian(z2_dim + action_dim, z1_dim, hidden)
        # p(z2_t | z1_t, z2_{t-1}, a_{t-1}), shared as q(z2_t | ...)
        self.z2_transition = Gaussian(z1_dim + z2_dim + action_dim, z2_dim, hidden)
        # q(z1_0 | f_0)
        self.z1_posterior_init = Gaussian(feature_dim, z1_dim, hidden)
        # q(z1_t | f_t, z2_{t-1}, a_{t-1})
        self.z1_posterior = Gaussian(feature_dim + z2_dim + action_dim, z1_dim, hidden)
        # p(r_t | z_t, a_t, z_{t+1})
        self.reward = Gaussian(2 * (z1_dim + z2_dim) + action_dim, 1, hidden)
        # p(x_t | z_t)
        self.decoder = ImageDecoder(z1_dim + z2_dim, decoder_channels, image_std)
        self.apply(init_weights)

    @property
    def z_dim(self) -> int:
        return self.z1_dim + self.z2_dim

    def sample_prior(
        self, z2_post: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Prior of z1 over t = 0..S given the posterior's z2 samples (B, S+1, Z2)."""
        # p(z1_0) = N(0, I)
        mean0 = torch.zeros_like(z2_post[:, :1, : self.z1_dim])
        std0 = torch.ones_like(mean0)
        # p(z1_t | z2_{t-1}, a_{t-1}), t = 1..S, all at once
        mean, std = self.z1_prior(torch.cat([z2_post[:, :-1], actions], dim=-1))
        return torch.cat([mean0, mean], dim=1), torch.cat([std0, std], dim=1)

    def sample_posterior(
        self,
        features: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Filter features (B, S+1, F) and actions (B, S, A) into z1 mean/std, z1, z2 samples."""
        # q(z1_0 | f_0), q(z2_0 | z1_0)
        z1_mean, z1_std = self.z1_posterior_init(features[:, 0])
        z1 = rsample(z1_mean, z1_std, generator)
        z2 = rsample(*self.z2_init(z1), generator)
        z1_means, z1_stds, z1s, z2s = [z1_mean], [z1_std], [z1], [z2]
        for t in range(1, actions.shape[1] + 1):
            a = actions[:, t - 1]
            # q(z1_t | f_t, z2_{t-1}, a_{t-1})
            z1_mean, z1_std = self.z1_posterior(torch.cat([features[:, t], z2, a], dim=-1))
            z1 = rsample(z1_mean, z1_std, generator)
            # q(z2_t | z1_t, z2_{t-1}, a_{t-1}) = p(z2_t | z1_t, z2_{t-1}, a_{t-1})
            z2 = rsample(*self.z2_transition(torch.cat([z1, z2, a], dim=-1)), generator)
            z1_means.append(z1_mean)
            z1_stds.append(z1_std)
            z1s.append(z1)
            z2s.append(z2)
        stack = lambda xs: torch.stack(xs, dim=1)  # noqa: E731
        return stack(z1_means), stack(z1_stds), stack(z1s), stack(z2s)

    def calculate_loss(
        self,
        features: torch.Tensor,
        images: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        step_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        decoder_autocast: torch.autocast | None = None,
    ) -> dict[str, torch.Tensor]:
        """The negative ELBO's three terms for one batch of windows.

        features (B, S+1, F) float; images (B, S+1, 3, 84, 84) float in [0, 1];
        actions (B, S, A); rewards (B, S). `step_mask` (B, S), 1 where step t (frame t to
        t+1) happened and 0 where it is the padding before an episode's reset frame (None: all
        real): a padded step adds nothing to the KL (entry t+1), the image term (frame t+1, a
        copy of the reset frame) or the reward term. `decoder_autocast`, when given, is the
        autocast context the decoder runs under (its output is cast back to fp32).
        """
        if step_mask is not None and bool(step_mask.all()):
            step_mask = None  # nothing padded: the unmasked (fused) path
        frame_mask = None
        if step_mask is not None:
            frame_mask = torch.cat([torch.ones_like(step_mask[:, :1]), step_mask], dim=1)
        # Sample from the posterior, evaluate the z1 prior on its z2 samples.
        z1_mean_q, z1_std_q, z1, z2 = self.sample_posterior(features, actions, generator)
        z1_mean_p, z1_std_p = self.sample_prior(z2, actions)

        # KL(q(z1_t | ...) || p(z1_t | ...)), summed over t and dims.
        kld = kl_divergence(z1_mean_q, z1_std_q, z1_mean_p, z1_std_p)
        if frame_mask is not None:
            kld = kld * frame_mask.unsqueeze(-1)
        kld = kld.mean(dim=0).sum()

        # Image reconstruction: -log p(x_t | z_t).
        z = torch.cat([z1, z2], dim=-1)
        if decoder_autocast is None:
            image_mean = self.decoder(z)
        else:
            with decoder_autocast:
                image_mean = self.decoder(z)
        # Fixed scalar std: sum_t,pixels -log N(x; mean, std^2), mean over the batch, is
        # 0.5 / std^2 * squared error / B + a constant; one fused squared-error kernel.
        std = self.decoder.std
        frame_constant = (math.log(std) + 0.5 * LOG_2PI) * images[0, 0].numel()
        if frame_mask is None:
            squared = F.mse_loss(image_mean.float(), images, reduction="sum")
            constant = frame_constant * images.shape[1]
        else:
            per_frame = F.mse_loss(image_mean.float(), images, reduction="none").sum((-3, -2, -1))
            squared = (per_frame * frame_mask).sum()
            constant = frame_constant * frame_mask.sum() / images.shape[0]
        image = squared * (0.5 / std**2 / images.shape[0]) + constant

        # Reward: -log p(r_t | z_t, a_t, z_{t+1}) on every real step. The terminal step is
        # real (a success's +25 arrives exactly there), so it is fitted; the reference's
        # (1 - done) mask kept the reward model from ever seeing a success.
        r_mean, r_std = self.reward(torch.cat([z[:, :-1], actions, z[:, 1:]], dim=-1))
        reward = gaussian_nll(rewards.unsqueeze(-1), r_mean, r_std)
        if step_mask is not None:
            reward = reward * step_mask.unsqueeze(-1)
        reward = reward.mean(dim=0).sum()
        return {"kld": kld, "image": image, "reward": reward}
