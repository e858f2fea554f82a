"""Per-dimension standardisation of the fusion feature before the SLAC latent model.

The frames of a manipulation task differ in a few small regions (the hand, a 5 cm block in an
84x84 view), so a freshly initialised encoder's feature varies across frames by ~1% of its
magnitude. The z1 posterior then sees a near-constant input next to its own sampling noise,
learns to ignore it, and the decoder settles on the mean image: `vtt bench representation
--feature-norm off --seed 1` (cpu preset, lr 1e-3) kept the posterior's spread across frames
at 0.002 for 1,000 model steps, with reconstructions worse than the mean frame (seed 0 did
escape, at about step 500). With each feature dimension standardised the spread is ~0.3
from the first steps in every run measured (docs/RESULTS.md, "Representation").

`FeatureNorm` always standardises with its running statistics, and no gradient flows through
them; inside `with norm.updating():` (the agent's model step, where the encoder learns the
representation) it first moves them toward the batch's statistics (the first batch sets them).
So the model step, the SAC encode, the alignment step, the actor-side `Policy` and evaluation
all compute one and the same map. (Normalising with the batch's own statistics in the model
step, as BatchNorm trains, was tried first: the encoder's raw output, free to drift under that
invariance, moved by several of its standard deviations within the ten-step memory of the
running statistics, and with them the reconstructions were worse than the mean image.)
Known weakness (docs/RESULTS.md, "Representation"): the raw feature is tiny (its spread
across frames ~0.001), so an Adam step on the encoder moves it by many of its own standard
deviations; the running statistics lag and the normalised feature jumps. At encoder lr 1e-3
a seed's model blew up within 300 steps that way (normalised values past 1,000, loss to
1e14). The cpu preset therefore trains the encoder at 1e-4 (`LatentConfig.encoder_lr`)
while the latent model keeps 1e-3, and every preset clips the normalised feature to +-10
(`clip`, `FusionConfig.feature_norm_clip`; an observation normaliser's usual guard,
Stable-Baselines3's VecNormalize clips at 10 too):
with the lower lr alone a learning run's model still blew up once, after 2,548 updates.
Following the batches faster (`momentum` 0.5) was worse.

The statistics are buffers, so they travel with the encoder's weights, checkpoints and
broadcasts, and they stay float32 in a module cast to bfloat16 (a bf16 running mean of ~1 has
a resolution of ~0.008, the size of the signal).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor, nn


class FeatureNorm(nn.Module):
    """(x - running_mean) / sqrt(running_var + eps) per dimension, clamped to +-`clip` when
    given; the running statistics follow the batch's inside `updating()`."""

    def __init__(self, dim: int, momentum: float = 0.1, eps: float = 1e-6,
                 clip: float | None = None) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"FeatureNorm dim must be >= 1, got {dim}")
        if not 0.0 < momentum <= 1.0:
            raise ValueError(f"FeatureNorm momentum must be in (0, 1], got {momentum}")
        if clip is not None and not clip > 0:
            raise ValueError(f"FeatureNorm clip must be None or > 0, got {clip}")
        self.dim, self.momentum, self.eps = dim, float(momentum), float(eps)
        self.clip = None if clip is None else float(clip)
        self.register_buffer("running_mean", torch.zeros(dim))
        self.register_buffer("running_var", torch.ones(dim))
        self.register_buffer("updates", torch.zeros(1, dtype=torch.long))  # model steps tracked
        self._updating = False

    def _apply(self, fn, recurse: bool = True):
        # `.to(torch.bfloat16)` and friends: keep the statistics float32 (see module doc),
        # from the float32 values, not from a rounded copy.
        before = {name: self._buffers[name] for name in ("running_mean", "running_var")}
        super()._apply(fn, recurse)
        for name, old in before.items():
            new = self._buffers[name]
            if new.dtype != torch.float32:
                self._buffers[name] = old.to(new.device)
        return self

    @contextlib.contextmanager
    def updating(self) -> Iterator[None]:
        """Move the running statistics toward each batch seen in the block."""
        previous, self._updating = self._updating, True
        try:
            yield
        finally:
            self._updating = previous

    def forward(self, x: Tensor) -> Tensor:
        """x (N, dim) float -> float32 (N, dim), standardised with the running statistics
        (updated from this batch first when updating; no gradient flows through them)."""
        x = x.float()
        if self._updating and x.shape[0] > 1:
            with torch.no_grad():
                mean = x.mean(0)
                var = x.var(0)
                if int(self.updates) == 0:  # start from the first batch, not from (0, 1)
                    self.running_mean.copy_(mean)
                    self.running_var.copy_(var)
                else:
                    self.running_mean.lerp_(mean, self.momentum)
                    self.running_var.lerp_(var, self.momentum)
                self.updates += 1
        out = (x - self.running_mean) * torch.rsqrt(self.running_var + self.eps)
        return out if self.clip is None else out.clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"{self.dim}, momentum={self.momentum}, eps={self.eps}, clip={self.clip}"
