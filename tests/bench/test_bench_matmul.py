"""`vtt bench matmul`: the measured peak and its JSON fields."""

from __future__ import annotations

import json

import pytest

from bench.matmul import load_peak, model_shapes, time_matmul
from services.cli import main


def test_time_matmul_counts_2mkn_and_honours_layout_and_batch():
    r = time_matmul(32, 16, 8, "fp32", min_time=0.01)
    assert r["gflop"] == pytest.approx(2 * 32 * 16 * 8 / 1e9)
    assert r["seconds"] > 0 and r["reps"] >= 2
    assert r["gflop_per_s"] == pytest.approx(r["gflop"] / r["seconds"])
    rb = time_matmul(32, 16, 8, "bf16", batch=3, layout="tn", min_time=0.01)
    assert rb["gflop"] == pytest.approx(3 * 2 * 32 * 16 * 8 / 1e9)
    assert (rb["dtype"], rb["batch"], rb["layout"]) == ("bf16", 3, "tn")


def test_model_shapes_are_the_paper_token_linears():
    shapes = {name: (m, k, n) for name, m, k, n in model_shapes("paper")}
    assert shapes["qkv"] == (32 * 9 * 40, 384, 3 * 384)  # B*(S+1) frames x 40 tokens
    assert shapes["mlp_up"] == (32 * 9 * 40, 384, 1536)
    assert shapes["chunk_mlp_up"] == (128 * 40, 384, 1536)


def test_bench_matmul_json(capsys, tmp_path):
    code = main(["bench", "matmul", "--threads", "1", "--square", "64,128", "--preset", "cpu",
                 "--min-time", "0.01", "--json"])
    assert code == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    r = json.loads(line)
    assert r["device"] == "cpu" and r["threads"] == 1
    assert set(r["peak_gflop_per_s"]) == {"fp32", "bf16"}
    names = {x["name"] for x in r["results"]}
    assert {"square_64", "square_128", "qkv", "mlp_up", "mlp_down"} <= names
    for dt in ("fp32", "bf16"):
        rows = [x for x in r["results"] if x["dtype"] == dt]
        assert len(rows) == len(names)
        assert r["peak_gflop_per_s"][dt] == pytest.approx(max(x["gflop_per_s"] for x in rows))
        assert all(x["gflop_per_s"] > 0 and x["gflop"] > 0 for x in rows)
    (tmp_path / "m.json").write_text(line + "\n")
    assert load_peak(str(tmp_path / "m.json"))["peak_gflop_per_s"] == r["peak_gflop_per_s"]
