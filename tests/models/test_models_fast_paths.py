"""The speed rewrites compute what the plain layers compute: the image decoder's forward (a
Linear for its first transposed conv, bias gradients apart, in-place activations), the image
NLL as one squared error, and the encoder's input conversion under autocast."""

from __future__ import annotations

import math

import pytest
import torch

from vtt.config import preset
from vtt.models import make_encoder
from vtt.models.latent import LOG_2PI, ImageDecoder, LatentModel


def _plain_decoder(decoder: ImageDecoder, z: torch.Tensor) -> torch.Tensor:
    """The decoder as a plain nn.Sequential over (N, Z, 1, 1)."""
    x = decoder.net(z.reshape(-1, z.shape[-1], 1, 1))
    return x.reshape(*z.shape[:-1], *x.shape[1:])


@pytest.mark.parametrize("channels_last", [False, True])
def test_decoder_matches_its_layers(channels_last):
    torch.manual_seed(0)
    decoder = ImageDecoder(24, channels=32)
    if channels_last:
        decoder.to(memory_format=torch.channels_last)
    z = torch.randn(2, 3, 24)
    target = torch.randn(2, 3, 3, 84, 84)

    outs, grads = [], []
    for forward in (decoder, lambda v: _plain_decoder(decoder, v)):
        decoder.zero_grad()
        zz = z.clone().requires_grad_(True)
        out = forward(zz)
        (out * target).sum().backward()
        outs.append(out.detach())
        grads.append([zz.grad, *(p.grad.clone() for p in decoder.parameters())])
    assert outs[0].shape == (2, 3, 3, 84, 84)
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-5, atol=1e-6)
    for fast, plain in zip(*grads, strict=True):
        torch.testing.assert_close(fast, plain, rtol=1e-4, atol=1e-5)


def test_decoder_bf16_autocast_close_to_its_layers():
    torch.manual_seed(0)
    decoder = ImageDecoder(24, channels=32).to(memory_format=torch.channels_last)
    z = torch.randn(4, 24)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast = decoder(z)
        plain = _plain_decoder(decoder, z)
    assert fast.dtype == plain.dtype == torch.bfloat16
    torch.testing.assert_close(fast.float(), plain.float(), rtol=0.05, atol=0.02)


def test_image_nll_is_the_gaussian_nll():
    torch.manual_seed(0)
    model = LatentModel(16, 3, z1_dim=8, z2_dim=16, hidden=32, decoder_channels=16)
    feats, actions = torch.randn(2, 4, 16), torch.rand(2, 3, 3) * 2 - 1
    images = torch.rand(2, 4, 3, 84, 84)
    gen = torch.Generator().manual_seed(1)
    losses = model.calculate_loss(feats, images, actions, torch.randn(2, 3), generator=gen)
    # The same posterior samples again, and the per-pixel Gaussian NLL written out.
    gen = torch.Generator().manual_seed(1)
    _, _, z1, z2 = model.sample_posterior(feats, actions, gen)
    mean = _plain_decoder(model.decoder, torch.cat([z1, z2], dim=-1))
    std = model.decoder.std
    nll = 0.5 * ((images - mean) / std).pow(2) + math.log(std) + 0.5 * LOG_2PI
    torch.testing.assert_close(losses["image"], nll.mean(dim=0).sum(), rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("name", ["concat", "vtt"])
def test_encoder_input_conversion_under_autocast_is_exact(name):
    """uint8 frames converted straight to bf16 (channels-last) give bitwise the features the
    fp32 conversion followed by autocast's own cast gives (before the feature norm)."""
    enc = make_encoder(preset("cpu", fusion={"name": name}).fusion, seed=0)
    rgb = torch.randint(0, 256, (5, 3, 84, 84), dtype=torch.uint8)
    wrench = torch.randn(5, 6) * 20.0
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        direct = enc(rgb, wrench)
        # As before the rewrite: an fp32 image, which the first convolution autocasts.
        image = rgb.float().sub_(127.5).mul_(2.0 / 255.0) if enc.signed_image \
            else rgb.float().mul_(1.0 / 255.0)
        feature, align, contact, _ = enc._encode(image, wrench / enc.wrench_scale)
        via_fp32 = (feature.float(), align.float(), contact.float())
        enc.to(memory_format=torch.channels_last)
        enc.image_memory_format = torch.channels_last
        channels_last = enc(rgb, wrench)
    for a, b, c in zip(direct, via_fp32, channels_last, strict=True):
        assert torch.equal(a, b)
        torch.testing.assert_close(a, c, rtol=2e-2, atol=2e-2)
