"""vtt.learning.eval_worker: an evaluation in a process of its own gives the in-process
evaluator's figures, can be cancelled within a step, and a dead worker is an error."""

from __future__ import annotations

import os
import signal

import pytest

from services.builder import agent_config
from vtt.agent import SlacAgent
from vtt.learning.eval_worker import EvalWorker, EvalWorkerError
from vtt.learning.evaluation import Evaluator

KW = {"episodes": 2, "seed": 77, "workers": 1, "max_steps": 15}


def test_the_workers_figures_are_the_in_process_evaluators():
    cfg = agent_config("tiny", "vtt", "reach")
    weights = SlacAgent(cfg).actor_weights()
    local = Evaluator("reach", cfg, **KW)
    try:
        want, want_random = local.evaluate(weights), local.evaluate_random()
    finally:
        local.close()
    worker = EvalWorker("reach", cfg, **KW)
    try:
        worker.submit({"v": 1}, weights, random=True)
        tag, answer = worker.wait()
        assert tag == {"v": 1} and worker.in_flight is None
        for key in ("success_rate", "mean_return", "mean_length", "episodes"):
            assert answer["result"][key] == want[key]
            assert answer["random"][key] == want_random[key]
        assert len(answer["episodes"]["returns"]) == 2 and answer["recordings"] == []
        worker.submit({"v": 2}, weights)  # again, without the baseline
        assert worker.wait()[1]["random"] is None
    finally:
        worker.close()


def test_a_cancel_ends_the_evaluation_without_an_answer_and_the_worker_goes_on():
    cfg = agent_config("tiny", "vtt", "reach")
    weights = SlacAgent(cfg).actor_weights()
    worker = EvalWorker("reach", cfg, episodes=50, seed=5, workers=1, max_steps=15)
    try:
        worker.submit({"v": 1}, weights)
        with pytest.raises(RuntimeError, match="in flight"):
            worker.submit({"v": 2}, weights)
        worker.cancel()
        assert worker.wait() == ({"v": 1}, None)
        worker.submit({"v": 3}, weights)
        tag, answer = worker.wait()
        assert tag == {"v": 3} and answer["result"]["episodes"] == 50
    finally:
        worker.close()


def test_a_worker_that_dies_is_an_error_with_its_exit_code():
    cfg = agent_config("tiny", "vtt", "reach")
    worker = EvalWorker("reach", cfg, episodes=200, seed=5, workers=1)
    try:
        worker.submit({"v": 1}, SlacAgent(cfg).actor_weights())
        os.kill(worker.pid, signal.SIGKILL)
        with pytest.raises(EvalWorkerError, match="died, exit code -9"):
            worker.wait()
    finally:
        worker.close()
