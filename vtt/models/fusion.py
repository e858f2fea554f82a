"""The visuo-tactile fusion interface: every encoder is a `FusionEncoder`.

`forward(rgb, wrench) -> FusionOutput(feature, align_logit, contact_logit)`. `rgb` is
(..., 3, 84, 84), uint8 (divided by 255 here) or float in [0, 1]; `wrench` is (..., 6) in N /
Nm (divided by `cfg.wrench_scale` here); any leading shape is allowed as long as both inputs
share it, and the outputs keep it. Outputs are always float32, also under
`torch.autocast(..., dtype=torch.bfloat16)`, so they feed fp32 losses and fp32 downstream
networks directly.

`forward_with_aux` also returns a dict of extra loss terms (only PoE has one: `kl`, the KL of
the fused posterior to the unit Gaussian prior, per sample). `attention(rgb, wrench, layer)`
returns a layer's head-averaged attention weights for transformer fusions; the others raise
`AttentionNotAvailable`.

The encoders: `vtt.models.vtt` (VTT), `vtt.models.mult` (MulT) on the shared token embedding
of `vtt.models.tokens`, and `vtt.models.baselines` (concat, PoE); build them with
`vtt.models.make_encoder`.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.spec import WRENCH_DIM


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
