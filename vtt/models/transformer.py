"""Transformer pieces shared by VTT and the MulT baseline.

Pre-norm blocks (ViT/DINO style, as the VTT reference): x + Attn(LN(x)), then x + MLP(LN(x)).
Attention runs through `F.scaled_dot_product_attention` (fused kernels, no T x T matrix kept
for backward); `Attention.weights` computes softmax(Q K^T / sqrt(d_h)) explicitly, only for
heatmaps. `TokenReadout` is VTT's output side: a per-token compression MLP d -> d/4 -> d/c,
flatten, an MLP to the feature, and Linear logit heads on the alignment and contact tokens.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class Attention(nn.Module):
    """Multi-head attention; self-attention by default, cross-attention given `context`.

    One `qkv` Linear holds the query, key and value projections (no bias, as the reference);
    for cross-attention the query rows are applied to `x` and the key/value rows to `context`.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.dropout = dropout
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.proj = nn.Linear(dim, dim)

    def _split(self, t: Tensor, n: int) -> tuple[Tensor, ...]:
        # (B, T, n*dim) -> n tensors (B, heads, T, head_dim)
        b, t_len, _ = t.shape
        t = t.view(b, t_len, n, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        return tuple(t.unbind(0))

    def _qkv(self, x: Tensor, context: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        if context is None:
            q, k, v = self._split(self.qkv(x), 3)
        else:
            dim = x.shape[-1]
            (q,) = self._split(F.linear(x, self.qkv.weight[:dim]), 1)
            k, v = self._split(F.linear(context, self.qkv.weight[dim:]), 2)
        return q, k, v

    def forward(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        q, k, v = self._qkv(x, context)
        p = self.dropout if self.training else 0.0
        if q.device.type == "cpu" and q.dtype != torch.float32:
            # The CPU SDPA kernels are several times slower in bf16 than in fp32 at T = 40
            # (backward most of all), and autocast would cast fp32 inputs back to bf16: run
            # the attention itself in fp32; the projections around it stay bf16.
            with torch.autocast("cpu", enabled=False):
                y = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), dropout_p=p)
            y = y.to(q.dtype)
        else:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
        b, _, t_len, _ = y.shape
        return self.proj(y.transpose(1, 2).reshape(b, t_len, -1))

    def weights(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """Attention weights (B, heads, T_query, T_key), computed explicitly."""
        q, k, _ = self._qkv(x, context)
        return (q.float() @ k.float().transpose(-2, -1) * self.head_dim**-0.5).softmax(-1)


def _mlp(dim: int, ratio: float, dropout: float) -> nn.Sequential:
    hidden = int(dim * ratio)
    layers = [nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)]
    if dropout > 0:
        layers = [*layers[:2], nn.Dropout(dropout), layers[2], nn.Dropout(dropout)]
    return nn.Sequential(*layers)


class Block(nn.Module):
    """Pre-norm self-attention block."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, num_heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, mlp_ratio, dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))

    def attention_weights(self, x: Tensor) -> Tensor:
        return self.attn.weights(self.norm1(x))


class CrossBlock(nn.Module):
    """Pre-norm cross-attention block (MulT): `x` queries attend to `context` keys/values."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim)
        self.attn = Attention(dim, num_heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, mlp_ratio, dropout)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        x = x + self.attn(self.norm_q(x), self.norm_kv(context))
        return x + self.mlp(self.norm2(x))


class TokenReadout(nn.Module):
    """Final LayerNorm, per-token compression, flatten, feature MLP, align/contact heads.

    Tokens are ordered [align, contact, ...]: the heads read token 0 and token 1.
    """

    def __init__(self, dim: int, num_tokens: int, compression: int, hidden: int, feature_dim: int):
        super().__init__()
        small = dim // compression
        self.norm = nn.LayerNorm(dim)
        self.compress_tokens = nn.Sequential(
            nn.Linear(dim, max(dim // 4, small)), nn.LeakyReLU(0.2),
            nn.Linear(max(dim // 4, small), small),
        )
        self.compress_layer = nn.Sequential(
            nn.Linear(num_tokens * small, hidden), nn.LeakyReLU(0.2), nn.Linear(hidden, feature_dim)
        )
        self.align_head = nn.Linear(dim, 1)
        self.contact_head = nn.Linear(dim, 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        x = self.norm(x)
        feature = self.compress_layer(self.compress_tokens(x).flatten(1))
        return feature, self.align_head(x[:, 0])[:, 0], self.contact_head(x[:, 1])[:, 0]
