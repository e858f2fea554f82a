"""Demonstration sets: recorded through the actors' chunker, read back exactly, refused when
they do not fit the run or were not finished."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.cli import main
from services.data.demos import (
    DemoError,
    check_fits,
    demo_summary,
    read_demos,
    read_manifest,
    record_demos,
)
from vtt import envs


def _episode(task: str, seed: int, chunk_steps: int):
    """The chunks' fields of one scripted episode stepped here, without the recorder."""
    env = envs.make(task)
    try:
        obs, _ = env.reset(seed=seed)
        frames, actions, rewards, ends = [obs["rgb"]], [], [], []
        done = False
        while not done:
            action = np.asarray(env.expert_action(), dtype=np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            frames.append(obs["rgb"])
            actions.append(action)
            rewards.append(reward)
            ends.append((terminated, truncated))
            done = terminated or truncated
        return np.stack(frames), np.stack(actions), np.array(rewards, np.float32), ends, info
    finally:
        env.close()


def test_a_recorded_set_reads_back_exactly(tmp_path):
    out = tmp_path / "reach_demos"
    manifest = record_demos("reach", episodes=2, out=out, seed=5, chunk_steps=3, progress=None)
    assert manifest["episodes"][1]["seed"] == 6 and manifest["policy"] == "scripted"
    assert manifest["success_rate"] == 1.0 and manifest["action_dim"] == 3
    again, chunks = read_demos(out)
    assert again == json.loads((out / "manifest.json").read_text()) == manifest
    assert len(chunks) == manifest["chunks"] == sum(e["chunks"] for e in manifest["episodes"])
    assert [c.chunk_seq for c in chunks] == list(range(len(chunks)))
    for k, record in enumerate(manifest["episodes"]):
        mine = [c for c in chunks if c.episode_id == k]
        frames, actions, rewards, ends, info = _episode("reach", 5 + k, 3)
        assert all(c.num_steps <= 3 for c in mine) and mine[0].first_step == 0
        assert np.array_equal(mine[0].rgb0, frames[0])
        assert np.array_equal(np.concatenate([c.rgb for c in mine]), frames[1:])
        assert np.array_equal(np.concatenate([c.action for c in mine]), actions)
        assert np.array_equal(np.concatenate([c.reward for c in mine]), rewards)
        got_ends = list(zip(np.concatenate([c.terminated for c in mine]).tolist(),
                            np.concatenate([c.truncated for c in mine]).tolist(), strict=True))
        assert got_ends == [tuple(map(bool, e)) for e in ends]
        assert mine[-1].ends_episode and record["length"] == len(actions)
        assert record["success"] == bool(info["success"])
        assert record["return"] == pytest.approx(float(rewards.sum()), abs=1e-3)
    summary = demo_summary(out, manifest)
    assert summary["episodes"] == 2 and summary["success_rate"] == 1.0


def test_sets_that_do_not_fit_or_did_not_finish_are_refused(tmp_path):
    out = tmp_path / "d"
    manifest = record_demos("reach", episodes=1, out=out, progress=None)
    check_fits(manifest, out, "reach", 3, (3, 84, 84))
    with pytest.raises(DemoError, match="recorded for task 'reach', this run has 'pushing'"):
        check_fits(manifest, out, "pushing", 3, (3, 84, 84))
    with pytest.raises(DemoError, match="action size 3, this run has 4"):
        check_fits(manifest, out, "reach", 4, (3, 84, 84))
    with pytest.raises(DemoError, match="image shape"):
        check_fits(manifest, out, "reach", 3, (3, 64, 64))
    with pytest.raises(DemoError, match="already holds a demonstration set"):
        record_demos("reach", episodes=1, out=out, progress=None)
    (out / "manifest.json").unlink()  # as a recording killed before its end leaves it
    with pytest.raises(DemoError, match="an unfinished recording"):
        read_manifest(out)
    with pytest.raises(DemoError, match="no demonstration set"):
        read_manifest(tmp_path / "nothing")


def test_vtt_demos_record_writes_a_set(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["demos", "record", "--task", "reach", "--episodes", "2", "--policy", "random",
                 "--out", str(out), "--env-set", "max_episode_steps=7", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["episodes"] == 2 and got["policy"] == "random"
    manifest, chunks = read_demos(out)
    assert manifest["env_overrides"] == {"max_episode_steps": 7}
    assert all(e["length"] <= 7 for e in manifest["episodes"])
    assert sum(c.num_steps for c in chunks) == manifest["steps"]
    assert main(["demos", "record", "--task", "reach", "--out", str(out)]) == 2  # taken


def test_vtt_local_learns_beside_a_set_and_refuses_one_of_another_task(tmp_path):
    import subprocess
    import sys

    demos = tmp_path / "reach_random"
    record_demos("reach", episodes=2, out=demos, policy="random",
                 env_overrides={"max_episode_steps": 12}, progress=None)
    base = [sys.executable, "-m", "services.cli", "local", "--recipe", "smoke", "--preset", "tiny",
            "--runs", str(tmp_path / "runs"), "--metrics-port", "-1", "--json"]
    wrong = subprocess.run([*base, "--task", "pushing", "--demos", str(demos)],
                           capture_output=True, text=True, timeout=120)
    assert wrong.returncode == 2
    assert wrong.stderr.strip().splitlines()[-1].endswith(
        "recorded for task 'reach', this run has 'pushing'")
    proc = subprocess.run([*base, "--steps", "200", "--min-steps", "60", "--pretrain", "2",
                           "--eval-every", "0", "--updates-per-step", "0.5",
                           "--demos", str(demos), "--demo-ratio", "0.5",
                           "--set", "sac.bc_weight=1.0"],
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["completed"] and summary["updates"] > 2
    assert summary["demos"]["episodes"] == 2 and summary["demos"]["policy"] == "random"
    from pathlib import Path

    config = json.loads((Path(summary["run_dir"]) / "config.json").read_text())
    assert config["local"]["demos"] == str(demos) and config["local"]["demo_ratio"] == 0.5
    # the replay's batches said which windows were demonstrations: the BC term ran and logged
    import csv

    with open(Path(summary["run_dir"]) / "train.csv") as f:
        bc = [r["sac/bc"] for r in csv.DictReader(f) if r["sac/bc"]]
    assert bc and all(float(v) >= 0 for v in bc)
