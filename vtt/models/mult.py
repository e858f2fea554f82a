"""MulT-style fusion baseline (Tsai et al., 2019) on VTT's tokens, compression and heads.

Image tokens attend to the tactile tokens and tactile tokens to the image tokens
(cross-attention blocks), then joint self-attention blocks run with the alignment and
contact tokens, then the same token compression and heads as VTT.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.tokens import TokenFusion
from vtt.models.transformer import Block, CrossBlock, TokenReadout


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
        d = cfg.embed_dim
        cross_depth = max(1, cfg.depth // 3)
        self_depth = max(1, cfg.depth - 2 * cross_depth)
        args = (d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout)
        self.image_from_tactile = nn.ModuleList(CrossBlock(*args) for _ in range(cross_depth))
        self.tactile_from_image = nn.ModuleList(CrossBlock(*args) for _ in range(cross_depth))
        self.blocks = nn.ModuleList(Block(*args) for _ in range(self_depth))
        self.readout = TokenReadout(
            d, self.num_tokens, cfg.compression, cfg.compress_hidden, cfg.feature_dim
        )

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        img = self.embed_patches(image)
        dtype = img.dtype
        tac = self.embed_tactile(wrench, dtype)
        pos = self.pos_embed.to(dtype)
        img, tac = img + pos[:, 2:-2], tac + pos[:, -2:]
        for img_block, tac_block in zip(self.image_from_tactile, self.tactile_from_image,
                                        strict=True):
            img, tac = img_block(img, tac), tac_block(tac, img)
        special = self.special_tokens(img.shape[0], dtype) + pos[:, :2]
        return torch.cat([special, img, tac], dim=1)
