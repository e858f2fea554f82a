"""Evaluation over W envs in worker processes: the same episodes, in episode order, as W = 1."""

from __future__ import annotations

import os

import pytest

from tests.conftest import user_error
from vtt.agent import SlacAgent
from vtt.config import preset
from vtt.learning.evaluation import Evaluator

MAX_STEPS = 12
# a big block: some random walks touch it within a few steps, so the episodes' lengths differ
# (seed 40: 12, 2, 12, 3, 12 steps) and the slots finish them out of episode order
OVERRIDES = {"block_half": 0.08}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie (exited, not reaped) counts as gone
        return f.read().split()[2] != "Z"


def _cfg():
    return preset("cpu", device="cpu", action_dim=3)  # reach: dx, dy, dz


def _episodes(ev: Evaluator) -> list[tuple]:
    """Per episode: success, return, length, the block's start xy and the hand's end xyz."""
    e = ev.last_episodes
    for xy, hand, path, length in zip(e["object_xy"], e["final_hand"], e["hand_path"],
                                      e["lengths"], strict=True):
        assert len(xy) == 2 and len(hand) == 3
        assert len(path) == length + 1  # after the reset and after each step
        assert max(abs(p - h) for p, h in zip(path[-1], hand[:2], strict=True)) < 1e-3
    return list(zip(e["successes"], e["returns"], e["lengths"],
                    map(tuple, e["object_xy"]), map(tuple, e["final_hand"]), strict=True))


def _evaluator(episodes: int, workers: int, seed: int = 40, cfg=None) -> Evaluator:
    return Evaluator("reach", cfg or _cfg(), episodes=episodes, seed=seed, max_steps=MAX_STEPS,
                     env_overrides=OVERRIDES, workers=workers)


@pytest.mark.parametrize("episodes", [5, 1])
def test_random_baseline_matches_one_env_in_order_and_workers_are_closed(episodes):
    """5 episodes over 2 slots (not a multiple of W; finished out of order, one slot idles at
    the end) and 1 episode (fewer than W): the random policy's episodes are exactly W = 1's,
    in episode order."""
    one = _evaluator(episodes, workers=1)
    try:
        r1 = one.evaluate_random()
        want = _episodes(one)
    finally:
        one.close()
    calls = []
    two = _evaluator(episodes, workers=2)
    pids = [env.pid for env in two.envs]
    try:
        assert len(pids) == min(2, episodes) and all(_alive(p) for p in pids)
        r2 = two.evaluate_random(progress=lambda *a: calls.append(a))
        assert _episodes(two) == want
        assert len(want) == episodes
        assert len({e[1] for e in want}) == episodes  # the episodes do differ
        if episodes == 5:  # lengths 12, 2, 12, 3, 12: episode 1 ends first, episode 4 last
            assert [e[2] for e in want] == [12, 2, 12, 3, 12]
        for key in ("success_rate", "mean_return", "mean_length", "episodes"):
            assert r2[key] == r1[key]
        assert [c[:2] for c in calls] == [(k, episodes) for k in range(1, episodes + 1)]
        assert calls[-1][2] == sum(e[0] for e in want)
    finally:
        two.close()
    assert not any(_alive(p) for p in pids)


def test_policy_over_two_envs_is_deterministic_and_ordered():
    """3 episodes with a real policy over 2 envs, twice: the same per-episode figures both
    times, and W = 1's episodes up to rounding (measured: returns within 2e-6; the encoder
    sees a batch of 2 frames instead of 1)."""
    cfg = _cfg()
    weights = SlacAgent(cfg).actor_weights()
    ev = _evaluator(3, workers=2, seed=7, cfg=cfg)
    pids = [env.pid for env in ev.envs]
    try:
        first = ev.evaluate(weights)
        once = _episodes(ev)
        again = ev.evaluate(weights)
        assert _episodes(ev) == once and len(once) == 3
        assert {k: first[k] for k in first if k != "eval_s"} == \
            {k: again[k] for k in again if k != "eval_s"}
        assert set(first) == {"success_rate", "mean_return", "mean_length", "episodes", "eval_s"}
        assert first["episodes"] == 3
    finally:
        ev.close()
    assert not any(_alive(p) for p in pids)
    one = _evaluator(3, workers=1, seed=7, cfg=cfg)
    try:
        one.evaluate(weights)
        single = _episodes(one)
    finally:
        one.close()
    assert [(e[0], e[2], e[3]) for e in single] == [(e[0], e[2], e[3]) for e in once]
    assert [e[1] for e in single] == pytest.approx([e[1] for e in once], abs=1e-3)
    assert [v for e in single for v in e[4]] == pytest.approx([v for e in once for v in e[4]],
                                                              abs=1e-3)  # the hands' ends


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers"):
        Evaluator("reach", _cfg(), episodes=1, workers=0)


def test_vtt_eval_takes_eval_workers(tmp_path, capsys):
    message = user_error(capsys, ["eval", str(tmp_path), "--eval-workers", "0"])
    assert "argument --eval-workers: must be > 0" in message
