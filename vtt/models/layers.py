"""Small building blocks shared by the fusion models and the SLAC networks."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def build_mlp(
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.LeakyReLU,
    output_activation: type[nn.Module] | None = None,
) -> nn.Sequential:
    """Linear layers `in_dim -> hidden... -> out_dim` with `activation` between them."""
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [nn.Linear(width, h), activation()]
        width = h
    layers.append(nn.Linear(width, out_dim))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


def init_weights(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for Linear and (transposed) conv layers: the
    reference's (and slac.pytorch's) init of every SLAC network, the fusion encoder included.
    Other parameters (LayerNorms, VTT's learned tokens and position embedding) keep theirs."""
    if isinstance(module, nn.Linear | nn.Conv2d | nn.ConvTranspose2d):
        nn.init.xavier_uniform_(module.weight, gain=1.0)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
