"""`vtt local` end to end: a short budget runs to completion and leaves its outputs."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import torch


def test_vtt_local_short_budget_completes_with_checkpoint_csv_and_plot(tmp_path):
    cmd = [sys.executable, "-m", "services.cli", "local", "--recipe", "smoke", "--steps", "300",
           "--min-steps", "60",
           "--pretrain", "2", "--eval-every", "150", "--eval-episodes", "1",
           "--updates-per-step", "0.5", "--runs", str(tmp_path), "--metrics-port", "0",
           "--progress-every", "2", "--json", "--preset", "tiny"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["completed"] and summary["env_steps"] >= 300
    assert summary["updates"] > 2 and summary["weights_version"] >= 1
    assert 0.0 <= summary["final_eval_success"] <= 1.0
    assert summary["actor_episodes"] >= 1 and 0 <= summary["actor_successes"] <= summary["actor_episodes"]
    assert 0.0 <= summary["actor_touching_share"] <= 1.0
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
    from vtt.learning.curves import read_train as read

    train = read(run_dir / "train.csv")  # every update's losses, a row per 20 of them
    assert {r["phase"] for r in train} == {"pretrain", "slac"}
    slac = [r for r in train if r["phase"] == "slac"]
    assert all(r["sac/critic"] == r["sac/critic"] and r["model/total"] == r["model/total"]
               for r in slac)  # not NaN: both steps ran in every window
    assert train[-1]["learner_step"] == summary["updates"]
    assert (run_dir / "train.png").read_bytes()[:4] == b"\x89PNG"
    # command.toml reads back to the flags of this run (a new folder: no run-dir saved)
    from services import cli

    parser = cli.build_parser(cli.discover())
    again = cli.parse(parser, ["local", "--config", str(run_dir / "command.toml")])
    first = cli.parse(parser, cmd[3:])
    def flags(args):
        return {k: v for k, v in vars(args).items() if k not in ("command_config", "_parser")}

    assert flags(again) == flags(first)


def test_vtt_local_minutes_budget_evaluates_the_best_checkpoint_on_held_out_seeds(
        tmp_path, capsys):
    from services.cli import main

    cmd = [sys.executable, "-m", "services.cli", "local", "--minutes", "0.4",
           "--final-eval-episodes", "2", "--min-steps", "60", "--pretrain", "2",
           "--eval-every", "60", "--eval-episodes", "1", "--updates-per-step", "0.05",
           "--runs", str(tmp_path),
           "--metrics-port", "-1", "--threads", "1", "--progress-every", "2",
           "--preset", "tiny"]  # no --json: --minutes prints the line
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, lines
    out = json.loads(lines[0])
    for key in ("final_eval_success", "random_success", "final_eval_return", "random_return",
                "env_steps", "updates", "best_checkpoint", "worst_model_loss_after_pretrain"):
        assert key in out, key
    assert out["completed"] and out["env_steps"] >= 60 and out["updates"] >= 1
    assert 24.0 <= out["train_wall_s"] < 24.0 + 60.0  # the clock, not a step count, ended it
    assert "final eval policy    2/2" in proc.stderr and "final eval random    2/2" in proc.stderr
    run_dir = Path(out["run_dir"])
    # --minutes on reach: the timed recipe's agent overrides reach the run's agent
    agent = json.loads((run_dir / "config.json").read_text())["agent"]
    assert agent["sac"]["lr"] == 1e-3 and agent["alignment_loss"] is False
    assert agent["latent"]["batch_size"] == 16
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert {k: final[k] for k in ("final_eval_success", "random_success", "best_checkpoint")} \
        == {k: out[k] for k in ("final_eval_success", "random_success", "best_checkpoint")}
    assert final["final_eval_seed"] >= 10_000 + 1  # periodic: seed 10000 only (1 episode)
    # one record per held-out episode, the policy's and the random policy's: where reach's
    # block started and where the hand ended
    records = final["episode_records"]
    for label, rate in (("policy", final["final_eval_success"]),
                        ("random", final["random_success"])):
        rows = records[label]
        assert [r["seed"] for r in rows] == [final["final_eval_seed"] + k for k in range(2)]
        assert sum(r["success"] for r in rows) / 2 == rate
        for r in rows:
            assert 0.40 <= r["object_xy"][0] <= 0.65 and -0.20 <= r["object_xy"][1] <= 0.20
            assert len(r["final_hand"]) == 3 and 1 <= r["length"] <= 50
            # the hand's xy after the reset and after each step, ending where the hand did
            assert len(r["hand_path"]) == r["length"] + 1
            assert max(abs(p - h) for p, h in zip(r["hand_path"][-1], r["final_hand"][:2],
                                                  strict=True)) < 1e-3
    assert records["policy"][0]["object_xy"] == records["random"][0]["object_xy"]  # same seed
    assert main(["viz", "outcomes", str(run_dir), "--out", str(tmp_path / "o.png"),
                 "--bins", "2"]) == 0
    printed = capsys.readouterr().out
    assert (tmp_path / "o.png").stat().st_size > 0
    assert "policy: success" in printed and "random: success" in printed
    assert json.loads((run_dir / "summary.json").read_text())["random_success"] \
        == out["random_success"]
    # best.pt holds the best row of eval.csv: success, then return, then the later one
    with open(run_dir / "eval.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    expected = rows[0]
    for r in rows[1:]:
        if (r["success_rate"], r["mean_return"]) >= (expected["success_rate"],
                                                        expected["mean_return"]):
            expected = r
    best = torch.load(run_dir / "checkpoints" / "best.pt", weights_only=True)
    assert out["best_checkpoint"] == str(run_dir / "checkpoints" / "best.pt")
    assert best["best"]["learner_step"] == best["counters"]["learner_step"] \
        == int(expected["learner_step"]) == out["best_eval"]["learner_step"]
    # vtt eval: a run folder means its best checkpoint
    assert main(["eval", str(run_dir), "--episodes", "1", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["which"] == "best" and got["learner_step"] == best["counters"]["learner_step"]


def test_final_eval_seeds_must_be_held_out():
    import pytest

    from services.run_spec import LocalConfig

    cfg = LocalConfig(seed=1, eval_episodes=20, final_eval_episodes=100)
    assert cfg.final_eval_seed >= cfg.eval_seed + cfg.eval_episodes
    with pytest.raises(ValueError, match="overlap"):
        LocalConfig(seed=1, eval_episodes=20, final_eval_episodes=100, final_eval_seed=9_950)
    LocalConfig(seed=1, eval_episodes=20, final_eval_episodes=100, final_eval_seed=9_901)
    with pytest.raises(ValueError, match="minutes"):
        LocalConfig(minutes=0)




def _local_cmd(run_dir, *extra):
    return [sys.executable, "-m", "services.cli", "local", "--recipe", "smoke", "--steps", "500",
            "--min-steps", "100",
            "--checkpoint-every", "20",
            "--pretrain", "5", "--updates-per-step", "0.5", "--eval-every", "100000",
            "--eval-episodes", "1", "--run-dir", str(run_dir), "--metrics-port", "-1",
            "--threads", "1", "--progress-every", "1", "--json", *extra,
            "--preset", "tiny"]


def test_vtt_local_killed_outright_resumes_from_its_checkpoint_and_saved_replay(tmp_path):
    import os
    import signal
    import time

    run_dir = tmp_path / "run"
    latest = run_dir / "checkpoints" / "latest.pt"
    with open(tmp_path / "first.log", "wb") as log:
        proc = subprocess.Popen(_local_cmd(run_dir), stdout=subprocess.DEVNULL, stderr=log)
        deadline = time.monotonic() + 240
        try:  # killed once a periodic checkpoint exists (20 iterations), mid-training
            while not latest.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
            assert latest.exists(), (tmp_path / "first.log").read_text()[-2000:]
            time.sleep(1.0)
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait(30)
    killed = torch.load(latest, weights_only=True)
    assert 0 < killed["env_steps"] < 500 and killed["wall_s"] > 0
    assert any((run_dir / "replay").glob("seg-*.log"))

    # the same folder without --resume is refused, and so is another run's config
    taken = subprocess.run(_local_cmd(run_dir), capture_output=True, text=True, timeout=120)
    assert taken.returncode != 0 and "already holds a run" in taken.stderr
    assert "Traceback" not in taken.stderr
    other = subprocess.run(_local_cmd(run_dir, "--resume", "--seed", "3"), capture_output=True,
                           text=True, timeout=120)
    assert other.returncode != 0 and "seed=0 (now 3)" in other.stderr, other.stderr[-800:]

    again = subprocess.run(_local_cmd(run_dir, "--resume"), capture_output=True, text=True,
                           timeout=400)
    assert again.returncode == 0, again.stderr[-3000:]
    summary = json.loads(again.stdout.strip().splitlines()[-1])
    assert summary["completed"] and summary["env_steps"] >= 500
    # the resumed actor's envs draw new scenes, not the first segment's again
    assert f"envs reseeded from stream {killed['env_steps']}" in again.stderr
    # the replay came back with at least every step the checkpoint had counted
    assert summary["replay_reloaded_steps"] >= killed["env_steps"]
    assert summary["updates"] > killed["counters"]["learner_step"]
    assert summary["resumed_wall_s"] >= killed["wall_s"] - 0.1
    assert summary["train_wall_s"] > summary["resumed_wall_s"]
    # the limiter held the ratio across the restart: no burst of updates on the old data
    iterations_after = summary["iterations"] - killed["counters"]["iterations"]
    new_steps = summary["env_steps"] - summary["replay_reloaded_steps"]
    assert iterations_after <= 0.5 * new_steps + 40, (iterations_after, new_steps)
