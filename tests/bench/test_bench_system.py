"""`vtt bench system` runs and reports its figures as one JSON line (slow: ~1 minute)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

FLOW_CONTROL = {"busy", "rate_limited", "out_of_order"}


@pytest.mark.slow
def test_bench_system_reports_flow_and_weight_versions(tmp_path):
    cmd = [sys.executable, "-m", "services.cli", "bench", "system", "--actors", "2",
           "--seconds", "15", "--tiny", "--workdir", str(tmp_path), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["env_steps_per_s"] > 0 and result["updates_per_s"] > 0
    assert all(v >= 2 for v in result["versions_received"].values()), result
    # flow control may refuse a request on a loaded host (the sender retries); the replay
    # must refuse no chunk for what it holds
    reasons = result["replay_rejected_by_reason"]
    assert sum(reasons.values()) == result["replay_rejected"], result
    assert set(reasons) <= FLOW_CONTROL, result
