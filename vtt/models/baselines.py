"""The fusion baselines of the paper: concatenation and product of experts.

Same feature size and heads as VTT, so the SLAC side cannot tell them apart:
- `ConcatFusion`: CNN image feature and wrench MLP feature, concatenated, LayerNorm, a Linear
  bottleneck to the feature size; align/contact logits from Linear heads on the fused vector.
- `PoEFusion`: image and wrench Gaussian experts and a fixed N(0, I) prior expert, fused by
  a product of experts (precision-weighted mean); the feature is a reparameterised sample in
  training mode and the fused mean in eval mode.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.fusion import FusionEncoder
from vtt.models.layers import build_mlp
from vtt.spec import WRENCH_DIM


def _image_cnn(channels: int, out_dim: int) -> nn.Sequential:
    """The reference's 5-layer CNN: 84x84 -> 41 -> 19 -> 8 -> 3 -> 1x1 of `out_dim` channels."""
    c = channels
    layers: list[nn.Module] = []
    # In-place activations: a convolution's output is not needed for its backward.
    for cin, cout in ((3, c), (c, 2 * c), (2 * c, 4 * c), (4 * c, 8 * c)):
        layers += [nn.Conv2d(cin, cout, 6, 2, 1), nn.LeakyReLU(0.2, inplace=True)]
    layers += [nn.Conv2d(8 * c, out_dim, 3, 2), nn.LeakyReLU(0.2, inplace=True), nn.Flatten()]
    return nn.Sequential(*layers)


def _check_cnn_input(cfg: FusionConfig) -> None:
    if cfg.image_size != 84:
        raise ValueError(f"the concat/poe image CNN is built for 84x84 images, not {cfg.image_size}")


class ConcatFusion(FusionEncoder):
    """Concatenation baseline (the reference's `Concatenation_Encoder`, widths from cfg)."""

    TACTILE_DIM = 32

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        _check_cnn_input(cfg)
        image_dim = 16 * cfg.cnn_channels  # 256 at the reference's 16
        fused = image_dim + self.TACTILE_DIM
        self.image_net = _image_cnn(cfg.cnn_channels, image_dim)
        self.image_norm = nn.LayerNorm(image_dim)
        self.tactile_net = nn.Sequential(
            nn.Tanh(), nn.Linear(WRENCH_DIM, self.TACTILE_DIM), nn.LayerNorm(self.TACTILE_DIM),
            nn.LeakyReLU(0.2),
        )
        self.fused_norm = nn.LayerNorm(fused)
        self.bottleneck = nn.Linear(fused, cfg.feature_dim)
        self.align_head = nn.Linear(fused, 1)
        self.contact_head = nn.Linear(fused, 1)

    def _encode(self, image: Tensor, wrench: Tensor) -> tuple[Tensor, Tensor, Tensor, dict]:
        x = torch.cat([self.image_norm(self.image_net(image)), self.tactile_net(wrench)], dim=-1)
        x = self.fused_norm(x)
        return self.bottleneck(x), self.align_head(x)[:, 0], self.contact_head(x)[:, 0], {}


class PoEFusion(FusionEncoder):
    """Product-of-experts baseline: image expert x wrench expert x N(0, I) prior expert.

    Each expert gives a diagonal Gaussian (mean, softplus variance) over the feature; the
    product has precision = sum of precisions and mean = precision-weighted mean. aux `kl` is
    KL(product || N(0, I)) summed over feature dimensions (the reference does not use it; the
    agent may add it with a weight).
    """

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        _check_cnn_input(cfg)
        z = cfg.feature_dim
        self.image_net = nn.Sequential(
            _image_cnn(cfg.cnn_channels, 16 * cfg.cnn_channels), nn.Linear(16 * cfg.cnn_channels, 2 * z)
        )
        self.tactile_net = nn.Sequential(nn.Tanh(), build_mlp(WRENCH_DIM, 2 * z, hidden=(64,)))
        self.norm = nn.LayerNorm(z)
        self.align_head = nn.Linear(z, 1)
        self.contact_head = nn.Linear(z, 1)

    @staticmethod
    def _gaussian(h: Tensor) -> tuple[Tensor, Tensor]:
        mean, raw = h.float().chunk(2, dim=-1)
        return mean, F.softplus(raw) + 1e-4

    def _encode(self, image: Tensor, wrench: Tensor) -> tuple[Tensor, Tensor, Tensor, dict]:
        m_img, v_img = self._gaussian(self.image_net(image))
        m_tac, v_tac = self._gaussian(self.tactile_net(wrench))
        # The prior expert N(0, 1) adds precision 1 and contributes 0 to the weighted mean.
        precision = 1.0 / v_img + 1.0 / v_tac + 1.0
        var = 1.0 / precision
        mean = (m_img / v_img + m_tac / v_tac) * var
        z = mean + var.sqrt() * torch.randn_like(mean) if self.training else mean
        kl = 0.5 * (var + mean.square() - 1.0 - var.log()).sum(-1)
        z = self.norm(z.to(self.param_dtype()))
        return z, self.align_head(z)[:, 0], self.contact_head(z)[:, 0], {"kl": kl}
