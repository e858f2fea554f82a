"""bench/config_walk.py: the walk's figures, and a real walk from `run_local` to the envs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from bench import config_walk

ROOT = Path(__file__).resolve().parents[2]


def test_returns_count_entries_into_a_module_left_earlier():
    assert config_walk.figures(["a", "b", "a", "c", "b", "d"]) == {
        "modules": 4, "steps": 6, "returns": 2}
    assert config_walk.figures(["a"]) == {"modules": 1, "steps": 1, "returns": 0}


def test_a_walk_starts_at_run_local_and_ends_at_the_first_env(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "config_walk.py"), "--json"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    walk = json.loads(r.stdout.strip().splitlines()[-1])
    assert walk["walk"][0] == "services.local.run" and walk["walk"][-1] == "vtt.envs"
    assert "services.run_spec" in walk["walk"] and walk["modules"] == len(set(walk["walk"]))
