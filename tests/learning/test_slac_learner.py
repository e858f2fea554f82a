"""vtt.learning.SlacLearner without a transport: the schedule over an in-memory batch source,
its counters and outputs, a stop, a resume."""

from __future__ import annotations

import threading

import numpy as np

from services.builder import agent_config
from vtt.agent import random_batch
from vtt.learning.curves import read_train
from vtt.learning.learner import LatestWeights, ScheduleConfig, SlacLearner


def _source(agent_cfg, seen: list):
    rng = np.random.default_rng(0)
    sizes = {"model": agent_cfg.latent.batch_size, "sac": agent_cfg.sac.batch_size,
             "misaligned": agent_cfg.latent.batch_size}

    def batches(kind: str, stop: threading.Event):
        seen.append(kind)
        return random_batch(sizes[kind], agent_cfg.seq_len, agent_cfg.action_dim, rng)

    return batches


def _learner(tmp_path, agent_cfg, seen, **cfg):
    schedule = ScheduleConfig(**{"task": "reach", "run_dir": str(tmp_path), "min_env_steps": 10,
                                 "pretrain_updates": 2, "eval_every_steps": 0,
                                 "eval_episodes": 1, "eval_workers": 1, "publish_every": 1,
                                 **cfg})
    return SlacLearner(schedule, agent_cfg, batches=_source(agent_cfg, seen),
                       publisher=LatestWeights())


def test_the_schedule_collects_pretrains_iterates_and_ends_with_an_evaluation(tmp_path):
    agent_cfg = agent_config("tiny", "vtt", "reach")
    seen: list = []
    learner = _learner(tmp_path, agent_cfg, seen, max_updates=3)
    stop = threading.Event()
    assert learner.step(stop) and learner.phase == "collect" and not seen  # waits for data
    learner.observe_replay_steps(12)
    phases = []
    while learner.step(stop):
        phases.append(learner.phase)
    assert phases[0] == "pretrain" and phases[-1] == "slac" and learner.phase == "done"
    assert learner.counters["pretrain_done"] == 2 and learner.counters["iterations"] == 3
    # pre-training: model + alignment steps; each iteration: model, SAC and alignment
    assert learner.counters["learner_step"] == 2 * 2 + 3 * 3
    assert seen == ["model", "misaligned"] * 2 + ["model", "sac", "misaligned"] * 3
    # v1 after pre-training, one per iteration, one at the end
    assert learner.publisher.version == learner.counters["weights_version"] == 5
    assert learner.publisher.learner_step == 13 and learner.publisher.weights
    assert learner.last_eval is not None and learner.summary()["best_eval"] is not None
    assert (tmp_path / "eval.csv").exists() and (tmp_path / "checkpoints" / "best.pt").exists()
    assert not learner.step(stop)
    learner.close()
    assert (tmp_path / "checkpoints" / "latest.pt").exists() and (tmp_path / "train.csv").exists()
    # iteration 0's alignment AUC (every ALIGNMENT_AUC_EVERY iterations) is in train.csv
    aucs = [r["alignment/auc"] for r in read_train(tmp_path / "train.csv")
            if r["alignment/auc"] == r["alignment/auc"]]
    assert len(aucs) == 1 and 0.0 <= aucs[0] <= 1.0

    # a resumed learner continues the counters and does not wait for the collection again
    again = _learner(tmp_path, agent_cfg, [], max_updates=4, resume=True)
    assert again.counters["iterations"] == 3 and again.counters["weights_version"] == 5
    assert again.run(threading.Event())["iterations"] == 4 and again.phase == "done"
    again.close(checkpoint=False)


def test_a_stop_ends_the_run_in_its_phase_without_the_final_evaluation(tmp_path):
    agent_cfg = agent_config("tiny", "vtt", "reach")
    learner = _learner(tmp_path, agent_cfg, [], pretrain_updates=5)
    learner.observe_replay_steps(20)
    stop = threading.Event()
    assert learner.step(stop) and learner.step(stop) and learner.phase == "pretrain"
    stop.set()
    assert not learner.step(stop)
    assert learner.phase == "pretrain" and learner.last_eval is None
    assert learner.counters["weights_version"] == 0  # a stopped learner publishes nothing
    learner.close(checkpoint=False, logs=False)


def test_the_replay_count_keeps_rising_when_the_replay_starts_over(tmp_path):
    learner = _learner(tmp_path, agent_config("tiny", "vtt", "reach"), [])
    for count in (5, 9, 2, 4):  # the replay restarted empty after 9
        learner.observe_replay_steps(count)
    assert learner.env_steps == 13
    learner.close(checkpoint=False, logs=False)


def test_the_iterations_go_on_while_an_evaluation_runs_in_its_own_process(tmp_path):
    """A periodic evaluation runs beside the updates: its row carries the env steps and
    learner step it started at, best.pt holds the state of that moment, and the next one
    falls due at the first mark past it; a close ends one in flight without a row."""
    import torch

    agent_cfg = agent_config("tiny", "vtt", "reach")
    learner = _learner(tmp_path, agent_cfg, [], eval_every_steps=50, eval_episodes=2,
                       pretrain_updates=0)
    stop = threading.Event()
    learner.observe_replay_steps(120)
    while learner._eval_started is None:  # collect, then the first iteration starts it
        assert learner.step(stop)
    started = dict(learner._eval_started)
    assert started["env_steps"] == 120 and learner.last_eval is None
    worker = learner._eval_worker.pid
    while learner.last_eval is None:
        assert learner.step(stop)
    steps_at_answer = learner.counters["learner_step"]
    assert steps_at_answer > started["learner_step"]  # the updates did not wait
    rows = (tmp_path / "eval.csv").read_text().splitlines()
    header, row = rows[0].split(","), dict(zip(rows[0].split(","), rows[1].split(","),
                                               strict=True))
    assert "learner_step" in header and int(row["learner_step"]) == started["learner_step"]
    assert int(row["env_steps"]) == 120 and learner.counters["next_eval_steps"] == 150
    best = torch.load(tmp_path / "checkpoints" / "best.pt", weights_only=True)
    assert best["counters"]["learner_step"] == started["learner_step"]
    assert best["best"]["learner_step"] == started["learner_step"]
    assert (tmp_path / "baseline.json").exists()  # the random policy's, once

    learner.observe_replay_steps(160)  # due again: the next evaluation starts, then a close
    while learner._eval_started is None:
        assert learner.step(stop)
    assert learner._eval_worker.pid == worker  # one worker for the run
    learner.close()
    assert len((tmp_path / "eval.csv").read_text().splitlines()) == 2  # no row for it


def test_a_worker_that_dies_is_an_error_unless_the_learner_is_stopping(tmp_path):
    import os
    import signal

    import pytest

    from vtt.learning.eval_worker import EvalWorkerError

    agent_cfg = agent_config("tiny", "vtt", "reach")
    learner = _learner(tmp_path, agent_cfg, [], eval_episodes=50)
    try:
        for expect_error in (True, False):
            learner._start_evaluation()
            os.kill(learner._eval_worker.pid, signal.SIGKILL)
            stop = threading.Event()
            if expect_error:
                with pytest.raises(EvalWorkerError, match="died"):
                    learner.evaluate(stop)
                learner._eval_worker.close()
                learner._eval_worker, learner._eval_started = None, None
            else:  # a signal that stops the learner killed the worker's envs too
                stop.set()
                assert learner.evaluate(stop) is None and learner._eval_started is None
        assert not (tmp_path / "eval.csv").exists()
    finally:
        learner.close(checkpoint=False, logs=False)
