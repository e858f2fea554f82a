"""`vtt local` end to end: a short budget runs to completion and leaves its outputs."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import torch

from bench.system import TINY


def test_vtt_local_short_budget_completes_with_checkpoint_csv_and_plot(tmp_path):
    cmd = [sys.executable, "-m", "services.cli", "local", "--steps", "300", "--min-steps", "60",
           "--pretrain", "2", "--eval-every", "150", "--eval-episodes", "1",
           "--updates-per-step", "0.05", "--runs", str(tmp_path), "--metrics-port", "0",
           "--progress-every", "2", "--json", *[a for s in TINY for a in ("--set", s)]]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["completed"] and summary["env_steps"] >= 300
    assert summary["updates"] > 2 and summary["weights_version"] >= 1
    assert 0.0 <= summary["final_eval_success"] <= 1.0
    run_dir = Path(summary["run_dir"])
    assert run_dir.parent == tmp_path and run_dir.name.startswith("reach-vtt-")
    assert "env_steps" in proc.stderr and "updates" in proc.stderr  # the progress line
    ckpt = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=True)
    assert ckpt["counters"]["learner_step"] == summary["updates"]
    with open(run_dir / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2 and float(rows[-1]["env_steps"]) >= 300
    assert (run_dir / "eval.png").read_bytes()[:4] == b"\x89PNG"
    baseline = json.loads((run_dir / "baseline.json").read_text())  # drawn on the curve
    assert baseline["task"] == "reach" and baseline["episodes"] == 1
    assert 0.0 <= baseline["success_rate"] <= 1.0 and baseline["mean_return"] < 25.0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["agent"]["fusion"]["embed_dim"] == 32
