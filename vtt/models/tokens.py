"""The token embedding VTT and MulT share, and the base class of the token fusions.

Tokens, in this order (T = 40 at 84x84 with 14x14 patches):

    0 align | 1 contact | 2..37 image patches (6x6, row-major) | 38 force | 39 torque

- image tokens: Conv2d(3, d, kernel = stride = patch_size) over the image ([-1, 1] with
  `cfg.center_patches`, else [0, 1]);
- tactile tokens: ONE Linear(6, 2d) from the scaled wrench, reshaped to (force, torque);
- alignment and contact tokens: learned vectors;
- a learned position/modality embedding over all T tokens (trunc-normal, std 0.02).

A `TokenFusion` builds them, runs its `tokens` (each fusion mixes them its own way), its joint
self-attention `blocks` and its `readout` (`vtt.models.transformer.TokenReadout`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vtt.config import FusionConfig
from vtt.models.fusion import FusionEncoder
from vtt.spec import WRENCH_DIM

ALIGN_TOKEN = 0
CONTACT_TOKEN = 1
FIRST_IMAGE_TOKEN = 2
NUM_TACTILE_TOKENS = 2  # force, torque


def token_names(grid: int) -> list[str]:
    """Names of the T = grid*grid + 4 tokens in sequence order."""
    image = [f"patch_{r}_{c}" for r in range(grid) for c in range(grid)]
    return ["align", "contact", *image, "force", "torque"]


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

    @property
    def token_names(self) -> list[str]:
        return token_names(self.grid)

    def embed_patches(self, image: Tensor) -> Tensor:
        """Image tokens (N, grid*grid, d), row-major, in the patch convolution's dtype."""
        return self.patch_embed(image).flatten(2).transpose(1, 2)

    def embed_tactile(self, wrench: Tensor, dtype: torch.dtype) -> Tensor:
        """Force and torque tokens (N, 2, d): one Linear(6, 2d), reshaped."""
        return self.tactile_embed(wrench).view(wrench.shape[0], NUM_TACTILE_TOKENS, -1).to(dtype)

    def special_tokens(self, n: int, dtype: torch.dtype) -> Tensor:
        """The alignment and contact tokens (n, 2, d), without their position embedding."""
        return torch.cat([self.align_token, self.contact_token], dim=1).to(dtype).expand(n, -1, -1)

    def tokens(self, image: Tensor, wrench: Tensor) -> Tensor:
        """Embedded input tokens (N, T, d) from flat, normalised inputs."""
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
