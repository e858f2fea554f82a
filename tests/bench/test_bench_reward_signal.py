"""vtt bench reward-signal: the fraction of random steps whose reward moved."""

from __future__ import annotations

import json

from bench.reward_signal import measure
from services.cli import main


def test_reachs_distance_reward_moves_at_nearly_every_step_and_a_huge_eps_sees_none():
    moving = measure("reach", episodes=2, overrides={"max_episode_steps": 20})
    assert moving["steps"] > 0 and moving["moved_fraction"] > 0.5
    assert moving["episodes_with_a_move"] == 1.0 and moving["within_episode_std"] > 0
    still = measure("reach", episodes=2, eps=1e9, overrides={"max_episode_steps": 20})
    assert still["moved_fraction"] == 0.0 and still["episodes_with_a_move"] == 0.0


def test_the_command_prints_a_row_per_task_and_refuses_a_bad_env_set(capsys):
    assert main(["bench", "reward-signal", "--tasks", "reach", "--episodes", "1",
                 "--env-set", "max_episode_steps=10", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["task"] for r in rows] == ["reach"] and rows[0]["steps"] <= 9
    assert main(["bench", "reward-signal", "--tasks", "reach", "--env-set", "nope=1"]) == 2
