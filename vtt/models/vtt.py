"""VTT, the visuo-tactile transformer (Chen et al., CoRL 2022, appendix and reference code).

- the input tokens of `vtt.models.tokens` (align, contact, image patches, force, torque, a
  learned position/modality embedding over all of them);
- N pre-norm blocks of joint self-attention over all tokens (self- and cross-modal at once);
- `TokenReadout`: LayerNorm, per-token compression d -> d/c, flatten, MLP to the feature z,
  and the alignment / contact logit heads (l_VTT = BCE(align) + BCE(contact), in the agent).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.tokens import TokenFusion
from vtt.models.transformer import Block, TokenReadout


class VTT(TokenFusion):
    """The visuo-tactile transformer encoder; see the module docstring."""

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)  # the token embedding (vtt.models.tokens)
        d = cfg.embed_dim
        self.blocks = nn.ModuleList(
            Block(d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.depth)
        )
        self.readout = TokenReadout(
            d, self.num_tokens, cfg.compression, cfg.compress_hidden, cfg.feature_dim
        )

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        """Embedded input tokens (N, T, d) from flat, normalised inputs."""
        patches = self.embed_patches(image)  # (N, 36, d)
        dtype = patches.dtype
        x = torch.cat([self.special_tokens(patches.shape[0], dtype), patches,
                       self.embed_tactile(wrench, dtype)], dim=1)
        return x + self.pos_embed.to(dtype)
