"""The GPU check (`vtt bench gpu`, `bench/gpu_check.sh`) run on the CPU at a tiny network: its
stages, timeouts and JSON outputs work without CUDA."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _summary(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def test_gpu_check_benches_on_the_cpu(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "services.cli", "bench", "gpu", "--device", "cpu", "--tiny",
           "--preset", "cpu", "--threads", "1", "--iters", "1", "--warmup", "0",
           "--policy-steps", "5", "--stages", "matmul,learner_fp32,policy_fp32",
           "--out", str(out), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    s = _summary(proc.stdout)
    assert s["ok"] and set(s["stages"]) == {"matmul", "learner_fp32", "policy_fp32"}
    assert json.loads((out / "summary.json").read_text())["stages"].keys() == s["stages"].keys()
    peak = json.loads((out / "matmul.json").read_text())["peak_gflop_per_s"]
    learner = s["stages"]["learner_fp32"]["result"]
    assert learner["device"] == "cpu" and learner["iterations_per_s"] > 0
    assert learner["peak_gflop_per_s"] == peak  # the roofline against stage 1's peak
    assert learner["peak_source"] == str(out / "matmul.json")
    assert learner["iteration_gflop"] > 0 and learner["iteration_fraction_of_peak"] > 0
    assert "breakdown_share" in learner
    policy = s["stages"]["policy_fp32"]["result"]
    assert policy["device"] == "cpu" and policy["step_ms"] > 0
    for stage in s["stages"]:
        assert (out / f"{stage}.log").exists() and (out / f"{stage}.json").exists()


def test_a_stage_past_its_timeout_is_killed_and_the_rest_still_run(tmp_path):
    from bench.gpu import run_stage

    row = run_stage("sleepy", [sys.executable, "-c", "import time; time.sleep(60)"], tmp_path,
                    timeout=1.0)
    assert row["timed_out"] and row["result"] is None and row["seconds"] < 30
    ok = run_stage("quick", [sys.executable, "-c", "print('{\"x\": 1}')"], tmp_path, timeout=30)
    assert ok["rc"] == 0 and ok["result"] == {"x": 1}
    assert json.loads((tmp_path / "quick.json").read_text()) == {"x": 1}


@pytest.mark.slow
def test_gpu_check_script_with_the_training_on_the_cpu(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, OUT=str(out), PYTHON=sys.executable)
    cmd = ["bash", str(ROOT / "bench" / "gpu_check.sh"), "--device", "cpu", "--tiny",
           "--preset", "cpu", "--train-preset", "cpu", "--threads", "1", "--iters", "1",
           "--warmup", "0", "--policy-steps", "5", "--actors", "2", "--learner-threads", "1",
           "--train-seconds", "8", "--train-min-steps", "60", "--train-pretrain", "2",
           "--no-train-bf16"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s = _summary(proc.stdout)
    assert s["ok"] and list(s["stages"]) == ["matmul", "learner_fp32", "learner_bf16",
                                             "policy_fp32", "policy_bf16", "train"]
    train = s["stages"]["train"]["result"]
    assert train["task"] == "pushing" and train["actors"] == 2
    assert train["env_steps_per_s"] > 0 and train["updates_per_s"] > 0
    assert all(train["alive_at_end"].values())
    assert s["stages"]["learner_bf16"]["result"]["bf16"] is True
    assert (out / "machine.txt").exists() and (out / "summary.json").exists()
