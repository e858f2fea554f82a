"""The learner's train.csv: per-window means, empty cells for terms not reported, one header
across a resume, and the figure."""

from __future__ import annotations

import math

import pytest

from vtt.learning.curves import TRAIN_COLUMNS as COLUMNS
from vtt.learning.curves import TrainLog
from vtt.learning.curves import read_train as read


def counters(step: int, phase: str = "slac") -> dict:
    return {"env_steps": 10 * step, "learner_step": step, "iterations": step, "phase": phase,
            "wall_s": 0.5 * step}


def test_rows_hold_window_means_and_leave_unreported_terms_empty(tmp_path):
    log = TrainLog(tmp_path, every=2)
    assert not log.add({"model/total": 1.0}, **counters(1, "pretrain"))
    assert log.add({"model/total": 3.0, "model/aux_kl": 7.0}, **counters(2, "pretrain"))
    for step, (critic, q) in enumerate([(4.0, 1.0), (6.0, 2.0)], start=3):
        log.add({"model/total": -1.0, "sac/critic": critic, "sac/q": q}, **counters(step))
    log.add({"sac/critic": 9.0}, **counters(5))
    log.flush(**counters(5))  # the last, partial window
    log.flush(**counters(5))  # nothing since: no row
    rows = read(tmp_path / "train.csv")
    assert [r["phase"] for r in rows] == ["pretrain", "slac", "slac"]
    assert rows[0]["model/total"] == 2.0 and math.isnan(rows[0]["sac/critic"])
    assert rows[1]["sac/critic"] == 5.0 and rows[1]["sac/q"] == 1.5
    assert rows[1]["model/total"] == -1.0 and rows[1]["learner_step"] == 4
    assert rows[2]["sac/critic"] == 9.0 and math.isnan(rows[2]["model/total"])
    assert "model/aux_kl" not in rows[0]  # diagnostics are not logged
    assert log.plot("t").read_bytes()[:4] == b"\x89PNG"


def test_a_resumed_log_appends_under_the_same_header(tmp_path):
    TrainLog(tmp_path, every=1).add({"sac/alpha": 0.1}, **counters(1))
    TrainLog(tmp_path, every=1).add({"sac/alpha": 0.2}, **counters(2))
    text = (tmp_path / "train.csv").read_text().splitlines()
    assert len(text) == 3 and text[0].split(",")[5:] == list(COLUMNS)
    assert [r["sac/alpha"] for r in read(tmp_path / "train.csv")] == [0.1, 0.2]


def test_an_empty_log_draws_nothing_and_bad_settings_are_refused(tmp_path):
    assert TrainLog(tmp_path).plot() is None
    with pytest.raises(ValueError, match="every"):
        TrainLog(tmp_path, every=0)
    log = TrainLog(tmp_path, every=1)
    with pytest.raises(ValueError, match="counters"):
        log.add({"sac/q": 1.0}, env_steps=1)
