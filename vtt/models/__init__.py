"""Visuo-tactile fusion encoders (VTT and baselines) and the SLAC networks.

`make_encoder(cfg)` builds the fusion named by `cfg.name` (one of `vtt.config.FUSIONS`):

    enc = make_encoder(preset("cpu").fusion)
    out = enc(rgb_uint8, wrench)          # FusionOutput(feature, align_logit, contact_logit)
    maps = enc.attention(rgb, wrench, -1) # (B, T, T), transformer fusions only
"""

from __future__ import annotations

import torch

from vtt.config import FUSIONS, FusionConfig
from vtt.models.fusion import (
    AttentionNotAvailable,
    ConcatFusion,
    FusionEncoder,
    FusionOutput,
    MulTFusion,
    PoEFusion,
)
from vtt.models.vtt import VTT

ENCODERS: dict[str, type[FusionEncoder]] = {
    "vtt": VTT,
    "concat": ConcatFusion,
    "poe": PoEFusion,
    "mult": MulTFusion,
}
assert set(ENCODERS) == set(FUSIONS)


def make_encoder(cfg: FusionConfig, seed: int | None = None) -> FusionEncoder:
    """Build the fusion encoder `cfg.name`; with `seed`, initialise from that seed without
    touching the global RNG state."""
    if cfg.name not in ENCODERS:
        raise ValueError(f"unknown fusion {cfg.name!r}; choose one of {sorted(ENCODERS)}")
    if seed is None:
        return ENCODERS[cfg.name](cfg)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ENCODERS[cfg.name](cfg)


def count_parameters(module: torch.nn.Module, trainable_only: bool = True) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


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
    "make_encoder",
]
