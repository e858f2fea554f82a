"""The fusion encoders (VTT, concat, poe, mult): shapes, attention, gradients, seeding, bf16."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tests.conftest import user_error
from vtt.config import FUSIONS, FusionConfig, preset
from vtt.models import (
    VTT,
    AttentionNotAvailable,
    FusionOutput,
    count_parameters,
    encoder_parameters,
    make_encoder,
    match_parameters,
)
from vtt.models.transformer import Attention

ATTENTION_FUSIONS = ("vtt", "mult")


def cpu_cfg(name: str, **overrides) -> FusionConfig:
    return preset("cpu", fusion={"name": name, **overrides}).fusion


def inputs(batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (batch, 3, 84, 84), dtype=torch.uint8, generator=g)
    wrench = torch.randn(batch, 6, generator=g) * 20.0
    return rgb, wrench


@pytest.fixture(scope="module", params=FUSIONS)
def cpu_encoder(request):
    return make_encoder(cpu_cfg(request.param), seed=0)


def test_cpu_preset_shapes_and_dtypes(cpu_encoder):
    rgb, wrench = inputs(3)
    out = cpu_encoder(rgb, wrench)
    assert isinstance(out, FusionOutput)
    f = cpu_encoder.feature_dim
    assert out.feature.shape == (3, f) and out.align_logit.shape == (3,)
    assert out.contact_logit.shape == (3,)
    assert all(t.dtype == torch.float32 and torch.isfinite(t).all() for t in out)


def test_leading_dims_match_flat_call(cpu_encoder):
    cpu_encoder.eval()
    rgb, wrench = inputs(6)
    flat = cpu_encoder(rgb, wrench)
    seq = cpu_encoder(rgb.view(2, 3, 3, 84, 84), wrench.view(2, 3, 6))
    assert seq.feature.shape == (2, 3, cpu_encoder.feature_dim)
    assert seq.align_logit.shape == (2, 3) and seq.contact_logit.shape == (2, 3)
    torch.testing.assert_close(seq.feature.view(6, -1), flat.feature, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(seq.contact_logit.view(6), flat.contact_logit, rtol=1e-4, atol=1e-5)
    cpu_encoder.train()


def test_uint8_and_float_images_agree(cpu_encoder):
    cpu_encoder.eval()
    rgb, wrench = inputs(2)
    a = cpu_encoder(rgb, wrench)
    b = cpu_encoder(rgb.float() / 255.0, wrench)
    torch.testing.assert_close(a.feature, b.feature)
    cpu_encoder.train()


def test_both_modalities_change_the_output(cpu_encoder):
    cpu_encoder.eval()
    rgb, wrench = inputs(2)
    base = cpu_encoder(rgb, wrench).feature
    other_rgb, other_wrench = inputs(2, seed=1)
    assert not torch.allclose(cpu_encoder(other_rgb, wrench).feature, base, atol=1e-5)
    assert not torch.allclose(cpu_encoder(rgb, other_wrench).feature, base, atol=1e-5)
    cpu_encoder.train()


@pytest.mark.parametrize("preset_name", ["paper", "real"])
@pytest.mark.parametrize("name", FUSIONS)
def test_large_presets_forward(preset_name, name):
    cfg = preset(preset_name, fusion={"name": name}).fusion
    enc = make_encoder(cfg, seed=0)
    rgb, wrench = inputs(1)
    with torch.no_grad():
        out = enc(rgb, wrench)
    assert out.feature.shape == (1, cfg.feature_dim) == (1, 288)
    assert out.align_logit.shape == (1,) and out.contact_logit.shape == (1,)


def test_paper_vtt_matches_reference_parameter_count():
    enc = make_encoder(preset("paper").fusion, seed=0)
    # The reference code's VTT has 11.93M parameters (the paper's table says 1.19M).
    assert 11_900_000 < count_parameters(enc) < 11_970_000
    assert enc.num_tokens == 40 and enc.token_names[:2] == ["align", "contact"]
    assert enc.token_names[-2:] == ["force", "torque"]


@pytest.mark.parametrize("name", ATTENTION_FUSIONS)
def test_attention_rows_sum_to_one(name):
    enc = make_encoder(cpu_cfg(name), seed=0)
    rgb, wrench = inputs(2)
    for layer in (0, -1):
        weights = enc.attention(rgb, wrench, layer=layer)
        assert weights.shape == (2, 40, 40)
        assert (weights >= 0).all()
        torch.testing.assert_close(weights.sum(-1), torch.ones(2, 40))
    with pytest.raises(ValueError, match="layer"):
        enc.attention(rgb, wrench, layer=len(enc.blocks))


@pytest.mark.parametrize("name", sorted(set(FUSIONS) - set(ATTENTION_FUSIONS)))
def test_attention_not_available(name):
    enc = make_encoder(cpu_cfg(name), seed=0)
    rgb, wrench = inputs(1)
    with pytest.raises(AttentionNotAvailable, match="no attention"):
        enc.attention(rgb, wrench)
    assert issubclass(AttentionNotAvailable, NotImplementedError)


def test_explicit_weights_are_the_fused_attention():
    torch.manual_seed(0)
    attn = Attention(32, 4)
    x = torch.randn(2, 10, 32)
    weights = attn.weights(x)  # (B, h, T, T)
    v = attn.qkv(x)[..., 64:].view(2, 10, 4, 8).transpose(1, 2)
    manual = attn.proj((weights @ v).transpose(1, 2).reshape(2, 10, 32))
    torch.testing.assert_close(attn(x), manual, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", FUSIONS)
def test_gradients_reach_every_parameter(name):
    enc = make_encoder(cpu_cfg(name), seed=0).train()
    rgb, wrench = inputs(4)
    out, aux = enc.forward_with_aux(rgb, wrench)
    loss = out.feature.square().mean() + out.align_logit.sum() + out.contact_logit.sum()
    loss = loss + sum(v.mean() for v in aux.values())
    loss.backward()
    missing = [n for n, p in enc.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == []


@pytest.mark.parametrize("name", FUSIONS)
def test_encoders_get_the_reference_init(name):
    """make_encoder gives every Linear and conv xavier-uniform weights and zero biases (the
    reference's init of its whole latent model, encoder included), not PyTorch's default;
    with `patch_init="conv"` the patch embedding too (test_patch_embedding_init: "linear")."""
    enc = make_encoder(dataclasses.replace(cpu_cfg(name), patch_init="conv"), seed=0)
    layers = [m for m in enc.modules() if isinstance(m, torch.nn.Linear | torch.nn.Conv2d)]
    assert layers
    for m in layers:
        fan_out, fan_in = m.weight.shape[0], m.weight[0].numel()
        if isinstance(m, torch.nn.Conv2d):
            fan_out *= m.weight[0, 0].numel()
        bound = (6.0 / (fan_in + fan_out)) ** 0.5
        w = m.weight.detach()
        assert w.abs().max() <= bound
        # uniform on [-bound, bound]: std bound / sqrt(3) (PyTorch's default is ~1/sqrt(3 fan_in))
        assert abs(w.std().item() / (bound / 3**0.5) - 1.0) < 0.25, m
        if m.bias is not None:
            assert torch.count_nonzero(m.bias) == 0


@pytest.mark.parametrize("name", ["vtt", "mult"])
@pytest.mark.parametrize("patch_init", ["conv", "linear"])
def test_patch_embedding_init(name, patch_init):
    """`patch_init` sets the fan-out the patch embedding's xavier bound counts: a Linear's
    (d) or the reference's Conv2d's (d * patch area); the rest of the encoder is unchanged."""
    cfg = dataclasses.replace(cpu_cfg(name), patch_init=patch_init)
    enc = make_encoder(cfg, seed=0)
    w = enc.patch_embed.weight.detach()
    fan_out, fan_in = w.shape[0], w[0].numel()
    if patch_init == "conv":
        fan_out *= w[0, 0].numel()
    bound = (6.0 / (fan_in + fan_out)) ** 0.5
    assert w.abs().max() <= bound
    assert abs(w.std().item() / (bound / 3**0.5) - 1.0) < 0.1
    other = make_encoder(dataclasses.replace(cfg, patch_init="conv" if patch_init == "linear"
                                             else "linear"), seed=0)
    differ = [k for k, v in enc.state_dict().items() if not torch.equal(v, other.state_dict()[k])]
    assert differ == ["patch_embed.weight"]


def test_patch_init_is_checked():
    with pytest.raises(ValueError, match="patch_init"):
        make_encoder(dataclasses.replace(cpu_cfg("vtt"), patch_init="lecun"))


@pytest.mark.parametrize("name", FUSIONS)
def test_same_seed_same_parameters(name):
    cfg = cpu_cfg(name)
    a, b, c = make_encoder(cfg, seed=3), make_encoder(cfg, seed=3), make_encoder(cfg, seed=4)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


@pytest.mark.parametrize("name", FUSIONS)
def test_bf16_autocast_close_to_fp32(name):
    enc = make_encoder(cpu_cfg(name), seed=0).eval()
    rgb, wrench = inputs(4)
    ref = enc(rgb, wrench)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low, _ = enc.forward_with_aux(rgb, wrench)
    for r, lo in zip(ref, low, strict=True):
        assert lo.dtype == torch.float32
        scale = r.abs().max().item() + 1e-3
        assert (lo - r).abs().max().item() < 0.05 * scale + 0.02
    if name in ATTENTION_FUSIONS:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            weights = enc.attention(rgb, wrench)
        torch.testing.assert_close(weights, enc.attention(rgb, wrench), atol=0.02, rtol=0.0)


def test_bf16_autocast_backward_runs():
    enc = make_encoder(cpu_cfg("vtt"), seed=0)
    rgb, wrench = inputs(2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = enc(rgb, wrench)
    (out.feature.square().mean() + out.align_logit.mean() + out.contact_logit.mean()).backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in enc.parameters())


def test_poe_samples_in_training_and_is_deterministic_in_eval():
    enc = make_encoder(cpu_cfg("poe"), seed=0)
    rgb, wrench = inputs(3)
    out, aux = enc.forward_with_aux(rgb, wrench)
    assert aux["kl"].shape == (3,) and (aux["kl"] >= 0).all()
    assert not torch.equal(out.feature, enc(rgb, wrench).feature)
    enc.eval()
    torch.testing.assert_close(enc(rgb, wrench).feature, enc(rgb, wrench).feature)


def test_no_aux_for_others():
    enc = make_encoder(cpu_cfg("vtt"), seed=0)
    assert enc.forward_with_aux(*inputs(1))[1] == {}


@pytest.mark.parametrize(
    ("rgb_shape", "wrench_shape", "match"),
    [
        ((3, 84, 84), (6,), "rgb must have shape"),
        ((2, 84, 84, 3), (2, 6), "rgb must have shape"),
        ((2, 3, 64, 64), (2, 6), "rgb must have shape"),
        ((2, 3, 84, 84), (2, 7), "wrench must have shape"),
        ((2, 3, 84, 84), (3, 6), "leading shapes differ"),
    ],
)
def test_bad_input_shapes_raise(rgb_shape, wrench_shape, match):
    enc = make_encoder(cpu_cfg("vtt"), seed=0)
    with pytest.raises(ValueError, match=match):
        enc(torch.zeros(rgb_shape, dtype=torch.uint8), torch.zeros(wrench_shape))


def test_bad_dtypes_raise():
    enc = make_encoder(cpu_cfg("concat"), seed=0)
    rgb, wrench = inputs(1)
    with pytest.raises(ValueError, match="wrench must be floating"):
        enc(rgb, wrench.long())
    with pytest.raises(ValueError, match="uint8 or floating"):
        enc(rgb.int(), wrench)
    with pytest.raises(ValueError, match="torch tensors"):
        enc(rgb.numpy(), wrench)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"patch_size": 13}, "patch_size"),
        ({"num_heads": 5}, "num_heads"),
        ({"compression": 1000}, "compression"),
        ({"feature_dim": 0}, "feature_dim"),
        ({"wrench_scale": 0.0}, "wrench_scale"),
    ],
)
def test_bad_config_raises(overrides, match):
    with pytest.raises(ValueError, match=match):
        make_encoder(cpu_cfg("vtt", **overrides))


def test_unknown_fusion_raises():
    cfg = cpu_cfg("vtt")
    cfg.name = "nope"
    with pytest.raises(ValueError, match="unknown fusion"):
        make_encoder(cfg)


def test_vtt_is_exported_as_a_class():
    assert isinstance(make_encoder(cpu_cfg("vtt")), VTT)


@pytest.mark.parametrize("name", FUSIONS)
def test_bf16_weights_for_inference(name):
    enc = make_encoder(cpu_cfg(name), seed=0).eval()
    rgb, wrench = inputs(3)
    ref = enc(rgb, wrench)
    with torch.inference_mode():
        low = enc.to(torch.bfloat16)(rgb, wrench)
    for r, lo in zip(ref, low, strict=True):
        assert lo.dtype == torch.float32
        assert (lo - r).abs().max().item() < 0.05 * (r.abs().max().item() + 1e-3) + 0.02


def test_viz_attention_command_with_weights(tmp_path, capsys):
    import json

    from safetensors.torch import save_file

    from services.cli import main

    enc = make_encoder(cpu_cfg("vtt"), seed=5)
    weights = tmp_path / "encoder.safetensors"
    save_file({f"encoder.{k}": v.contiguous() for k, v in enc.state_dict().items()}, weights)
    out = tmp_path / "viz"
    code = main(["viz", "attention", "--weights", str(weights), "--task", "reach", "--steps", "40",
                 "--layer", "0", "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["layer"] == 0 and summary["task"] == "reach"
    for path in summary["files"]:
        with open(path, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert 0.0 < summary["contact_to_image"] < 1.0

    wrong = tmp_path / "concat.safetensors"
    save_file(make_encoder(cpu_cfg("concat")).state_dict(), wrong)
    assert "does not hold" in user_error(
        capsys, ["viz", "attention", "--weights", str(wrong), "--out", str(out)])


@pytest.mark.parametrize("name", ["concat", "poe"])
def test_match_parameters_widens_the_baseline(name):
    vtt_cfg = preset("real").fusion
    goal = encoder_parameters(vtt_cfg)
    matched = match_parameters(preset("real", fusion={"name": name}).fusion, vtt_cfg)
    assert matched.cnn_channels > preset("real").fusion.cnn_channels
    assert abs(count_parameters(make_encoder(matched)) - goal) < 0.05 * goal


@pytest.mark.parametrize("name", ATTENTION_FUSIONS)
def test_token_fusions_see_centred_images(name):
    """With center_patches (the default) VTT and MulT compute on the image in [-1, 1]: the
    same outputs as the [0, 1] encoder fed 2x - 1 (uint8 and float inputs alike)."""
    rgb, wrench = inputs()
    centred = make_encoder(cpu_cfg(name), seed=0).eval()
    plain = make_encoder(cpu_cfg(name, center_patches=False), seed=0).eval()
    unit = rgb.float() / 255.0
    with torch.no_grad():
        want = plain(unit * 2.0 - 1.0, wrench)
        for image in (rgb, unit):
            got = centred(image, wrench)
            torch.testing.assert_close(got.feature, want.feature, rtol=1e-5, atol=1e-5)
        assert not torch.allclose(plain(unit, wrench).feature, want.feature)


def test_cnn_fusions_see_unit_images():
    rgb, wrench = inputs()
    a = make_encoder(cpu_cfg("concat"), seed=0).eval()
    b = make_encoder(cpu_cfg("concat", center_patches=False), seed=0).eval()
    with torch.no_grad():
        torch.testing.assert_close(a(rgb, wrench).feature, b(rgb, wrench).feature)
