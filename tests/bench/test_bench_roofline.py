"""The roofline of `vtt bench learner`: FLOP counts against hand counts, the time buckets, and
the bench's JSON fields (old ones kept, new ones beside them)."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from bench import _roofline as rl
from services.cli import main


def test_one_linear_layer_matches_the_hand_count():
    b, i, o = 64, 48, 40
    layer = nn.Linear(i, o)
    x = torch.randn(b, i, requires_grad=True)

    def step(inp):
        layer(inp).sum().backward()

    c = rl.count_step(step, x)
    # forward 2*b*i*o; backward: grad of the input and of the weight, 2*b*i*o each
    assert c["gflop"] * 1e9 == pytest.approx(6 * b * i * o)
    assert c["gflop_by_class"]["matmul"] == pytest.approx(c["gflop"])
    shapes = {(s["m"], s["k"], s["n"]) for s in c["matmul_shapes"]}
    assert (b, i, o) in shapes  # the forward product, as run
    assert sum(s["gflop"] for s in c["matmul_shapes"]) == pytest.approx(c["gflop"])
    assert all(s["dtype"] == "fp32" and s["calls"] >= 1 for s in c["matmul_shapes"])


def test_cpu_attention_is_counted_as_by_hand():
    bsz, heads, t, d = 3, 2, 10, 8
    q, k, v = (torch.randn(bsz, heads, t, d) for _ in range(3))

    def fwd(_):
        with torch.no_grad():
            F.scaled_dot_product_attention(q, k, v)

    c = rl.count_step(fwd, None)
    assert c["gflop_by_class"]["attention"] * 1e9 == pytest.approx(4 * bsz * heads * t * t * d)


def test_matmul_bound_times_the_timed_shapes_and_scales_the_rest():
    shapes = [{"m": 1, "k": 1, "n": 1, "batch": 0, "layout": "nn", "dtype": "fp32", "gflop": 3.0},
              {"m": 2, "k": 2, "n": 2, "batch": 0, "layout": "nn", "dtype": "fp32", "gflop": 1.0}]
    bound = rl.matmul_bound(shapes, {rl.shape_key(shapes[0]): 30.0})
    assert bound["seconds"] == pytest.approx(0.1 + 1.0 / 30.0)
    assert bound["coverage"] == pytest.approx(0.75)
    assert rl.top_shapes(shapes, coverage=0.7) == shapes[:1]


def test_profiler_events_fall_into_the_named_buckets():
    assert rl.bucket_of("aten::addmm") == "matmul"
    assert rl.bucket_of("aten::mkldnn_convolution") == "conv"
    assert rl.bucket_of("aten::_scaled_dot_product_flash_attention_for_cpu") == "attention"
    assert rl.bucket_of("aten::native_layer_norm_backward") == "layer_norm"
    assert rl.bucket_of("aten::_fused_adam_") == "optimiser"
    assert rl.bucket_of("Optimizer.step#Adam.step") == "optimiser"
    assert rl.bucket_of("aten::copy_") == "copies"
    assert rl.bucket_of("aten::cat") == "copies"
    assert rl.bucket_of("autograd::engine::evaluate_function: MmBackward0") == "autograd"
    assert rl.bucket_of("aten::gelu") == "elementwise"
    assert rl.bucket_of("sm90_xmma_gemm_bf16bf16_bf16f32", device_kernel=True) == "matmul"
    assert set(rl.BUCKETS) >= {"attention", "layer_norm", "optimiser", "copies", "python"}


def test_bench_learner_reports_the_roofline_beside_its_old_fields(capsys):
    code = main(["bench", "learner", "--preset", "tiny", "--iters", "1", "--warmup", "0",
                 "--threads", "1", "--shape-min-time", "0.01", "--json"])
    assert code == 0
    out = capsys.readouterr().out
    r = json.loads(out.strip().splitlines()[-1])
    parts = ("model", "sac", "alignment")
    for key in ("iteration_s", "model_s", "sac_s", "alignment_s"):  # kept, comparable
        assert r[key] > 0
    assert r["iteration_s"] == pytest.approx(sum(r[f"{p}_s"] for p in parts))
    for p in parts:
        assert r[f"{p}_gflop"] > 0
        assert r[f"{p}_gflop_per_s"] == pytest.approx(r[f"{p}_gflop"] / r[f"{p}_s"])
        assert r[f"{p}_fraction_of_peak"] == pytest.approx(
            r[f"{p}_gflop_per_s"] / r["peak_gflop_per_s"]["fp32"])
        assert r[f"{p}_gflop_by_class"]["matmul"] > 0
        assert r[f"{p}_gflop_by_class"]["attention"] > 0  # VTT's SDPA, counted on the CPU
        assert r[f"{p}_matmul_bound_s"] > 0 and r[f"{p}_top_shapes"]
        assert r[f"{p}_top_shapes"][0]["measured_gflop_per_s"] > 0
    assert r["model_gflop_by_class"]["conv"] > 0  # patch embedding and decoder
    assert r["iteration_gflop"] == pytest.approx(sum(r[f"{p}_gflop"] for p in parts))
    assert set(r["peak_gflop_per_s"]) == {"fp32"}  # the step's precision only
    assert all(v > 0 for v in r["peak_gflop_per_s"].values())
    for p in (*parts, "iteration"):
        share = r["breakdown_share"][p]
        assert set(share) == set(rl.BUCKETS)
        assert sum(share.values()) >= 0.99  # busy time + Python = the profiled wall
        assert share["matmul"] > 0 and share["optimiser"] > 0
    assert "roofline" in out and "where the time goes" in out
    from vtt.hardware import cpu_bf16_units

    assert r["bf16"] is False and r["bf16_units"] is cpu_bf16_units()  # fp32 unless --bf16
