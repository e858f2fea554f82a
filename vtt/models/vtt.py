"""VTT, the visuo-tactile transformer (Chen et al., CoRL 2022, appendix and reference code).

Tokens, in this order (T = 40 at 84x84 with 14x14 patches):

    0 align | 1 contact | 2..37 image patches (6x6, row-major) | 38 force | 39 torque

- image tokens: Conv2d(3, d, kernel = stride = patch_size) over the [0, 1] image;
- tactile tokens: ONE Linear(6, 2d) from the scaled wrench, reshaped to (force, torque);
- alignment and contact tokens: learned vectors;
- a learned position/modality embedding over all T tokens (trunc-normal, std 0.02);
- N pre-norm blocks of joint self-attention over all tokens (self- and cross-modal at once);
- `TokenReadout`: LayerNorm, per-token compression d -> d/c, flatten, MLP to the feature z,
  and the alignment / contact logit heads (l_VTT = BCE(align) + BCE(contact), in the agent).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.fusion import WRENCH_DIM, TokenFusion
from vtt.models.transformer import Block, TokenReadout

ALIGN_TOKEN = 0
CONTACT_TOKEN = 1
FIRST_IMAGE_TOKEN = 2
NUM_TACTILE_TOKENS = 2  # force, torque


def token_names(grid: int) -> list[str]:
    """Names of the T = grid*grid + 4 tokens in sequence order."""
    image = [f"patch_{r}_{c}" for r in range(grid) for c in range(grid)]
    return ["align", "contact", *image, "force", "torque"]


class VTT(TokenFusion):
    """The visuo-tactile transformer encoder; see the module docstring for the token layout."""

    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        d = cfg.embed_dim
        self.grid = cfg.image_size // cfg.patch_size
        self.num_image_tokens = self.grid * self.grid
        self.num_tokens = 2 + self.num_image_tokens + NUM_TACTILE_TOKENS
        self.patch_embed = nn.Conv2d(3, d, kernel_size=cfg.patch_size, stride=cfg.patch_size)
        self.tactile_embed = nn.Linear(WRENCH_DIM, NUM_TACTILE_TOKENS * d)
        self.align_token = nn.Parameter(torch.zeros(1, 1, d))
        self.contact_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, self.num_tokens, d))
        for p in (self.align_token, self.contact_token, self.pos_embed):
            nn.init.trunc_normal_(p, std=0.02)
        self.blocks = nn.ModuleList(
            Block(d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.depth)
        )
        self.readout = TokenReadout(
            d, self.num_tokens, cfg.compression, cfg.compress_hidden, cfg.feature_dim
        )

    @property
    def token_names(self) -> list[str]:
        return token_names(self.grid)

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        """Embedded input tokens (N, T, d) from flat, normalised inputs."""
        n = image.shape[0]
        patches = self.patch_embed(image).flatten(2).transpose(1, 2)  # (N, 36, d)
        tactile = self.tactile_embed(wrench).view(n, NUM_TACTILE_TOKENS, -1)  # (N, 2, d)
        dtype = patches.dtype
        x = torch.cat(
            [
                self.align_token.to(dtype).expand(n, -1, -1),
                self.contact_token.to(dtype).expand(n, -1, -1),
                patches,
                tactile.to(dtype),
            ],
            dim=1,
        )
        return x + self.pos_embed.to(dtype)
