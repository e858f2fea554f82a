"""Visuo-tactile fusion encoders (VTT and baselines) and the SLAC networks.

`make_encoder(cfg)` builds the fusion named by `cfg.name` (one of `vtt.config.FUSIONS`):

    enc = make_encoder(preset("cpu").fusion)
    out = enc(rgb_uint8, wrench)          # FusionOutput(feature, align_logit, contact_logit)
    maps = enc.attention(rgb, wrench, -1) # (B, T, T), transformer fusions only
"""

from __future__ import annotations

import dataclasses

import torch

from vtt.config import FUSIONS, FusionConfig
from vtt.models.baselines import ConcatFusion, PoEFusion
from vtt.models.fusion import AttentionNotAvailable, FusionEncoder, FusionOutput
from vtt.models.layers import init_weights
from vtt.models.mult import MulTFusion
from vtt.models.vtt import VTT

ENCODERS: dict[str, type[FusionEncoder]] = {
    "vtt": VTT,
    "concat": ConcatFusion,
    "poe": PoEFusion,
    "mult": MulTFusion,
}
assert set(ENCODERS) == set(FUSIONS)


def make_encoder(cfg: FusionConfig, seed: int | None = None) -> FusionEncoder:
    """Build the fusion encoder `cfg.name` with the reference's init (`init_weights`: xavier
    weights, zero biases on every Linear and conv); with `seed`, initialise from that seed
    without touching the global RNG state.

    Build encoders here, not through their classes: PyTorch's default init leaves the VTT
    feature's spread across frames about 8x smaller (docs/MODELS.md "Init")."""
    if cfg.name not in ENCODERS:
        raise ValueError(f"unknown fusion {cfg.name!r}; choose one of {sorted(ENCODERS)}")
    if cfg.patch_init not in ("conv", "linear"):
        raise ValueError(f"patch_init must be 'conv' or 'linear', got {cfg.patch_init!r}")
    if seed is None:
        return _init(ENCODERS[cfg.name](cfg))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return _init(ENCODERS[cfg.name](cfg))


def _init(encoder: FusionEncoder) -> FusionEncoder:
    encoder.apply(init_weights)
    patch_embed = getattr(encoder, "patch_embed", None)
    if patch_embed is not None and encoder.cfg.patch_init == "linear":
        weight = patch_embed.weight
        torch.nn.init.xavier_uniform_(weight.data.view(weight.shape[0], -1))
    return encoder


def count_parameters(module: torch.nn.Module, trainable_only: bool = True) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def encoder_parameters(cfg: FusionConfig) -> int:
    """Trainable parameter count of `make_encoder(cfg)`, built on the meta device (no memory)."""
    with torch.device("meta"):
        return count_parameters(ENCODERS[cfg.name](cfg))


def match_parameters(cfg: FusionConfig, target: FusionConfig | int) -> FusionConfig:
    """A copy of `cfg` whose CNN width (`cnn_channels`, concat and poe) is chosen so that its
    parameter count is closest to `target` (a count, or the config of e.g. the VTT to match).

    The ablation "parameter-matched baselines": `match_parameters(concat_cfg, vtt_cfg)`.
    Transformer fusions are returned unchanged (MulT already has VTT's block count).
    """
    goal = target if isinstance(target, int) else encoder_parameters(target)
    if cfg.name not in ("concat", "poe"):
        return dataclasses.replace(cfg)
    def count(c: int) -> int:
        return encoder_parameters(dataclasses.replace(cfg, cnn_channels=c))

    lo, hi = 1, 1024  # the count grows with the width: bisect for the first width >= goal
    while lo < hi:
        mid = (lo + hi) // 2
        lo, hi = (mid + 1, hi) if count(mid) < goal else (lo, mid)
    best = min((lo - 1, lo) if lo > 1 else (lo,), key=lambda c: abs(count(c) - goal))
    return dataclasses.replace(cfg, cnn_channels=best)


__all__ = [
    "ENCODERS",
    "VTT",
    "AttentionNotAvailable",
    "ConcatFusion",
    "FusionEncoder",
    "FusionOutput",
    "MulTFusion",
    "PoEFusion",
    "count_parameters",
    "encoder_parameters",
    "make_encoder",
    "match_parameters",
]
