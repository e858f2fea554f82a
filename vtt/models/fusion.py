"""The visuo-tactile fusion interface and the three baselines: concat, poe and mult.

Every fusion is a `FusionEncoder`: `forward(rgb, wrench) -> FusionOutput(feature,
align_logit, contact_logit)`. `rgb` is (..., 3, 84, 84), uint8 (divided by 255 here) or float
in [0, 1]; `wrench` is (..., 6) in N / Nm (divided by `cfg.wrench_scale` here); any leading
shape is allowed as long as both inputs share it, and the outputs keep it. Outputs are always
float32, also under `torch.autocast(..., dtype=torch.bfloat16)`, so they feed fp32 losses and
fp32 downstream networks directly.

`forward_with_aux` also returns a dict of extra loss terms (only PoE has one: `kl`, the KL of
the fused posterior to the unit Gaussian prior, per sample). `attention(rgb, wrench, layer)`
returns a layer's head-averaged attention weights for transformer fusions; the others raise
`AttentionNotAvailable`.

Baselines (same feature size, same heads, so the SLAC side cannot tell them apart):
- `ConcatFusion`: CNN image feature and wrench MLP feature, concatenated, LayerNorm, a Linear
  bottleneck to the feature size; align/contact logits from Linear heads on the fused vector.
- `PoEFusion`: image and wrench Gaussian experts and a fixed N(0, I) prior expert, fused by
  a product of experts (precision-weighted mean); the feature is a reparameterised sample in
  training mode and the fused mean in eval mode.
- `MulTFusion`: MulT-style; image tokens attend to tactile tokens and tactile tokens to image
  tokens (cross-attention blocks), then joint self-attention blocks with the alignment and
  contact tokens, then the same token compression and heads as VTT (`vtt.models.vtt`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.layers import build_mlp

WRENCH_DIM = 6


class FusionOutput(NamedTuple):
    """What every fusion encoder returns; shapes for inputs with leading shape (B,)."""

    feature: Tensor  # (B, feature_dim) float32: the latent feature the SLAC model consumes
    align_logit: Tensor  # (B,) float32: logit that image and wrench come from the same frame
    contact_logit: Tensor  # (B,) float32: logit that the hand is in contact


class AttentionNotAvailable(NotImplementedError):
    """Raised by `attention()` on a fusion that has no attention to show."""


def check_fusion_config(cfg: FusionConfig) -> None:
    """Raise ValueError on sizes the encoders cannot be built with."""
    if cfg.image_size <= 0 or cfg.patch_size <= 0 or cfg.image_size % cfg.patch_size:
        raise ValueError(
            f"patch_size {cfg.patch_size} must divide image_size {cfg.image_size} (both > 0)"
        )
    if cfg.embed_dim <= 0 or cfg.num_heads <= 0 or cfg.embed_dim % cfg.num_heads:
        raise ValueError(
            f"embed_dim {cfg.embed_dim} must be a positive multiple of num_heads {cfg.num_heads}"
        )
    if cfg.compression <= 0 or cfg.embed_dim // cfg.compression < 1:
        raise ValueError(
            f"compression {cfg.compression} must be in 1..embed_dim ({cfg.embed_dim})"
        )
    for name in ("depth", "feature_dim", "compress_hidden", "cnn_channels"):
        if getattr(cfg, name) <= 0:
            raise ValueError(f"FusionConfig.{name} must be > 0, got {getattr(cfg, name)}")
    if cfg.wrench_scale <= 0:
        raise ValueError(f"FusionConfig.wrench_scale must be > 0, got {cfg.wrench_scale}")
    if not 0.0 <= cfg.dropout < 1.0:
        raise ValueError(f"FusionConfig.dropout must be in [0, 1), got {cfg.dropout}")


class FusionEncoder(nn.Module):
    """Base class: input checks and normalisation, leading-shape handling, float32 outputs.

    Subclasses implement `_encode(image, wrench)` on flat inputs: image float (N, 3, H, W) in
    [0, 1], wrench float (N, 6) already divided by `wrench_scale`; it returns (feature (N, F),
    align_logit (N,), contact_logit (N,), aux dict of (N,) tensors).
    """

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__()
        check_fusion_config(cfg)
        self.cfg = cfg
        self.feature_dim = cfg.feature_dim
        self.image_size = cfg.image_size
        self.wrench_scale = float(cfg.wrench_scale)
        # The image the encoder's first layer sees: [0, 1] (False), or [-1, 1] (True; the
        # token fusions with `cfg.center_patches`, see TokenFusion).
        self.signed_image = False
        # Memory format of the image handed to the first convolution (the agent, whose
        # convolutions run channels-last, sets torch.channels_last).
        self.image_memory_format = torch.preserve_format

    # -- inputs -------------------------------------------------------------------------

    def _inputs(self, rgb: Tensor, wrench: Tensor) -> tuple[torch.Size, Tensor, Tensor]:
        if not isinstance(rgb, Tensor) or not isinstance(wrench, Tensor):
            raise ValueError(
                f"rgb and wrench must be torch tensors, got {type(rgb).__name__} and "
                f"{type(wrench).__name__}"
            )
        size = self.image_size
        if rgb.dim() < 4 or tuple(rgb.shape[-3:]) != (3, size, size):
            raise ValueError(
                f"rgb must have shape (..., 3, {size}, {size}) with at least one leading "
                f"dimension, got {tuple(rgb.shape)}"
            )
        if wrench.dim() < 2 or wrench.shape[-1] != WRENCH_DIM:
            raise ValueError(
                f"wrench must have shape (..., {WRENCH_DIM}), got {tuple(wrench.shape)}"
            )
        lead = rgb.shape[:-3]
        if wrench.shape[:-1] != lead:
            raise ValueError(
                f"rgb and wrench leading shapes differ: rgb {tuple(rgb.shape)}, "
                f"wrench {tuple(wrench.shape)}"
            )
        # Inputs take the parameters' dtype: float32 normally, bfloat16 for a module converted
        # with `.to(torch.bfloat16)` for inference. The image only feeds a convolution, which
        # under autocast casts it to the autocast dtype: that cast is done here, in the same
        # copy as the conversion (the same values), in `image_memory_format`.
        dtype = self.param_dtype()
        image_dtype = dtype
        if dtype == torch.float32 and torch.is_autocast_enabled(rgb.device.type):
            image_dtype = torch.get_autocast_dtype(rgb.device.type)
        image = rgb.reshape(-1, 3, size, size)
        if rgb.dtype == torch.uint8:
            if self.signed_image:
                # (x - 127.5) * 2/255: the subtraction is exact in bf16, so bf16 gets the
                # fp32 result's rounding (all 256 values checked)
                image = image.to(image_dtype).sub_(127.5).mul_(2.0 / 255.0)
            else:
                image = image.to(image_dtype).mul_(1.0 / 255.0)
        elif rgb.is_floating_point():
            image = image.to(image_dtype)
            if self.signed_image:
                image = image * 2.0 - 1.0
        else:
            raise ValueError(f"rgb must be uint8 or floating point, got {rgb.dtype}")
        if self.image_memory_format != torch.preserve_format:
            image = image.contiguous(memory_format=self.image_memory_format)
        if not wrench.is_floating_point():
            raise ValueError(f"wrench must be floating point, got {wrench.dtype}")
        wrench = (wrench.reshape(-1, WRENCH_DIM).float() / self.wrench_scale).to(dtype)
        return lead, image, wrench

    def param_dtype(self) -> torch.dtype:
        """The floating dtype of the parameters (inputs are converted to it)."""
        return next(self.parameters()).dtype

    # -- forward ------------------------------------------------------------------------

    def _encode(self, image: Tensor, wrench: Tensor) -> tuple[Tensor, Tensor, Tensor, dict]:
        raise NotImplementedError

    def forward_with_aux(self, rgb: Tensor, wrench: Tensor) -> tuple[FusionOutput, dict]:
        """`forward` plus a dict of extra per-sample loss terms (leading shape, float32)."""
        lead, image, wrench = self._inputs(rgb, wrench)
        feature, align, contact, aux = self._encode(image, wrench)
        out = FusionOutput(
            feature.float().reshape(*lead, self.feature_dim),
            align.float().reshape(lead),
            contact.float().reshape(lead),
        )
        return out, {k: v.float().reshape(lead) for k, v in aux.items()}

    def forward(self, rgb: Tensor, wrench: Tensor) -> FusionOutput:
        return self.forward_with_aux(rgb, wrench)[0]

    def attention(self, rgb: Tensor, wrench: Tensor, layer: int = -1) -> Tensor:
        raise AttentionNotAvailable(
            f"fusion {self.cfg.name!r} has no attention weights to show; "
            "attention maps exist for the transformer fusions 'vtt' and 'mult'"
        )


def check_layer(layer: int, depth: int) -> int:
    """A block index in -depth..depth-1, normalised to 0..depth-1 (ValueError otherwise)."""
    if not -depth <= layer < depth:
        raise ValueError(f"layer must be in {-depth}..{depth - 1} for depth {depth}, got {layer}")
    return layer % depth


class TokenFusion(FusionEncoder):
    """A fusion that builds a token sequence (`tokens`), runs joint self-attention `blocks`
    over it and reads the feature and both logits out (`readout`): VTT and MulT.

    With `cfg.center_patches` (the default) the patch embedding sees the image in [-1, 1]
    instead of [0, 1]. A 14x14 linear patch of these mostly static scenes is dominated by the
    image's mean; centred, the part of a patch token that changes between frames is ~3x larger
    against the part that does not (12% -> 35% at init, cpu preset, reach frames), and the
    latent model leaves the mean-image plateau earlier (three seeds; docs/RESULTS.md
    "Representation").
    """

    blocks: nn.ModuleList
    readout: nn.Module

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self.signed_image = bool(cfg.center_patches)

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        raise NotImplementedError

    def _encode(self, image: Tensor, wrench: Tensor) -> tuple[Tensor, Tensor, Tensor, dict]:
        x = self.tokens(image, wrench)
        for block in self.blocks:
            x = block(x)
        feature, align, contact = self.readout(x)
        return feature, align, contact, {}

    @torch.no_grad()
    def attention(self, rgb: Tensor, wrench: Tensor, layer: int = -1) -> Tensor:
        """Head-averaged attention weights (B, T, T) of joint self-attention block `layer`;
        rows sum to 1."""
        index = check_layer(layer, len(self.blocks))
        lead, image, wrench = self._inputs(rgb, wrench)
        if len(lead) != 1:
            raise ValueError(f"attention() takes a batch (B, 3, H, W), got {tuple(rgb.shape)}")
        x = self.tokens(image, wrench)
        for block in self.blocks[:index]:
            x = block(x)
        return self.blocks[index].attention_weights(x).mean(1).float()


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


class MulTFusion(TokenFusion):
    """MulT-style cross-modal transformer with VTT's tokens, compression and heads.

    Stage 1 (`cross_depth = max(1, depth // 3)` layers): image tokens attend to the tactile
    tokens and tactile tokens attend to the image tokens, both directions in parallel from
    the previous layer's streams. Stage 2 (`max(1, depth - 2 * cross_depth)` layers): joint
    self-attention over [align, contact, image, tactile]. At depth 6 that is 2 + 2 cross and
    2 self blocks: as many blocks (and about as many parameters) as VTT. `attention()` shows
    stage 2.
    """

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        from vtt.models.transformer import Block, CrossBlock, TokenReadout

        d = cfg.embed_dim
        self.grid = cfg.image_size // cfg.patch_size
        self.num_tokens = 2 + self.grid * self.grid + 2
        cross_depth = max(1, cfg.depth // 3)
        self_depth = max(1, cfg.depth - 2 * cross_depth)
        self.patch_embed = nn.Conv2d(3, d, kernel_size=cfg.patch_size, stride=cfg.patch_size)
        self.tactile_embed = nn.Linear(WRENCH_DIM, 2 * d)
        self.align_token = nn.Parameter(torch.zeros(1, 1, d))
        self.contact_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, self.num_tokens, d))
        for p in (self.align_token, self.contact_token, self.pos_embed):
            nn.init.trunc_normal_(p, std=0.02)
        args = (d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout)
        self.image_from_tactile = nn.ModuleList(CrossBlock(*args) for _ in range(cross_depth))
        self.tactile_from_image = nn.ModuleList(CrossBlock(*args) for _ in range(cross_depth))
        self.blocks = nn.ModuleList(Block(*args) for _ in range(self_depth))
        self.readout = TokenReadout(
            d, self.num_tokens, cfg.compression, cfg.compress_hidden, cfg.feature_dim
        )

    @property
    def token_names(self) -> list[str]:
        from vtt.models.vtt import token_names

        return token_names(self.grid)

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        n = image.shape[0]
        img = self.patch_embed(image).flatten(2).transpose(1, 2)
        dtype = img.dtype
        tac = self.tactile_embed(wrench).view(n, 2, -1).to(dtype)
        pos = self.pos_embed.to(dtype)
        img, tac = img + pos[:, 2:-2], tac + pos[:, -2:]
        for img_block, tac_block in zip(self.image_from_tactile, self.tactile_from_image, strict=True):
            img, tac = img_block(img, tac), tac_block(tac, img)
        special = torch.cat([self.align_token, self.contact_token], dim=1).to(dtype) + pos[:, :2]
        return torch.cat([special.expand(n, -1, -1), img, tac], dim=1)
